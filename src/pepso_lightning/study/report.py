"""Aggregates a study's run folders into tables, paired statistics, figures and ``report.md``.

Everything is read back from the folders (``runs/<id>/result.json``, ``batch_losses.json``,
``logs/pso_history.pt``), so a report can be rebuilt from a finished or partly finished study.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pepso_lightning.runs.figures import figure, legend, panel, plot_slack
from pepso_lightning.runs.layout import (
    BATCH_LOSSES_FILE,
    FIGURES_DIR,
    RESULT_FILE,
    STUDY_REPORT_FILE,
    pso_history_path,
    study_run_dir,
)
from pepso_lightning.study.invocation import Invocation, report_head, write_study_files
from pepso_lightning.study.presets import CASE_LABELS, StudyPreset
from pepso_lightning.study.runner import RunSpec
from pepso_lightning.study.scoring import score_keys
from pepso_lightning.study.stats import bounds, paired_summary

__all__ = [
    "load_results",
    "summarise",
    "write_report",
    "publish_report",
    "overall_verdict",
    "TRAIN_KEYS",
    "TEST_KEYS",
    "KFOLD_KEYS",
]

# Tables 2-3: means over the epochs of the training losses (the paper's Error_total = position +
# orientation terms of the loss) and of the training errors in metres / degrees.
TRAIN_KEYS = [
    ("train/loss", "total loss"),
    ("train/loss_position", "position loss"),
    ("train/loss_orientation", "orientation loss"),
    ("train/position_error_m", "position error (m)"),
    ("train/orientation_error_deg", "orientation error (deg)"),
]
TEST_KEYS = [
    ("test/position_error_m", "position error (m)"),
    ("test/orientation_error_deg", "orientation error (deg)"),
    ("test/esa_score", "ESA score"),
]
# Tables 7-9: the held-out fold's errors after the last epoch ("total" = ESA score here).
KFOLD_KEYS = [
    ("val/position_error_m", "position error (m)"),
    ("val/orientation_error_deg", "orientation error (deg)"),
    ("val/esa_score", "ESA score (total)"),
]
INIT_LABELS = {"user": "backbone as given by model.weights", "hard": "hard-pretrained checkpoint"}
# The figures, in the study's figures/ folder.
FIRST_EPOCH_FIGURE = "fig3_first_epoch_losses.png"
EPOCHS_FIGURE = "fig4_losses_per_epoch.png"
SLACK_FIGURE = "fig5_slack.png"


def load_results(runs: Sequence[RunSpec], study_dir: str | Path) -> dict[str, dict[str, Any]]:
    """``{run_id: result.json contents}`` of the finished runs."""
    out = {}
    for spec in runs:
        path = study_run_dir(study_dir, spec.run_id) / RESULT_FILE
        if path.is_file():
            out[spec.run_id] = json.loads(path.read_text())
    return out


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


def _epoch_mean(result: dict[str, Any], key: str) -> float:
    values = [_num(r[key]) for r in result["epochs"] if key in r]
    return sum(values) / len(values) if values else math.nan


def _last(result: dict[str, Any], key: str) -> float:
    for record in reversed(result["epochs"]):
        if key in record:
            return _num(record[key])
    return math.nan


def summarise(preset: StudyPreset, runs: Sequence[RunSpec], results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per-run values, per-case means/SDs and paired comparisons against ``c1``."""
    grid = [s for s in runs if s.kind == "grid" and s.run_id in results]
    kfold = [s for s in runs if s.kind == "kfold" and s.run_id in results]
    summary: dict[str, Any] = {
        "grid": {},
        "kfold": {},
        "paired": [],
        "missing": [s.run_id for s in runs if s.run_id not in results],
    }
    # The ESA score, and the preset's scoring rule beside it when it names one (study/scoring.py).
    test_keys, kfold_keys = TEST_KEYS + score_keys(preset.score, "test"), KFOLD_KEYS + score_keys(preset.score, "val")
    for init in preset.inits:
        per_case: dict[str, dict[int, dict[str, float]]] = {}
        for spec in grid:
            if spec.init != init:
                continue
            res = results[spec.run_id]
            values = {k: _epoch_mean(res, k) for k, _ in TRAIN_KEYS}
            values.update({k: _num(res["test"].get(k)) for k, _ in test_keys})
            values["fit_time_s"] = _num(res["fit_time_s"])
            per_case.setdefault(spec.case, {})[spec.seed] = values
        summary["grid"][init] = per_case
        control = per_case.get("c1", {})
        for case, by_seed in per_case.items():
            if case == "c1":
                continue
            seeds = sorted(set(control) & set(by_seed))
            if not seeds:
                continue
            for key, label in test_keys + TRAIN_KEYS[:3]:
                pairs = ([control[x][key] for x in seeds], [by_seed[x][key] for x in seeds])
                row = {"study": f"{init} init", "case": case, "metric": key, "label": label, "paired_by": "seed"}
                summary["paired"].append({**row, **_paired_row(*pairs)})
    per_case_fold: dict[str, dict[int, dict[str, float]]] = {}
    for spec in kfold:
        assert spec.fold is not None
        per_case_fold.setdefault(spec.case, {})[spec.fold] = {k: _last(results[spec.run_id], k) for k, _ in kfold_keys}
    summary["kfold"] = per_case_fold
    control = per_case_fold.get("c1", {})
    for case, by_fold in per_case_fold.items():
        folds = sorted(set(control) & set(by_fold))
        if case == "c1" or not folds:
            continue
        for key, label in kfold_keys:
            pairs = ([control[f][key] for f in folds], [by_fold[f][key] for f in folds])
            row = {"study": "K-fold", "case": case, "metric": key, "label": label, "paired_by": "fold"}
            summary["paired"].append({**row, **_paired_row(*pairs)})
    return summary


def _paired_row(control: list[float], treatment: list[float]) -> dict[str, float]:
    """The paired summary of ``treatment - control`` and, from 2 pairs on, the 95% prediction interval
    of one new pair's difference (what a single paired run, as the paper reports, could show)."""
    row: dict[str, float] = paired_summary(control, treatment).as_dict()
    if len(control) >= 2:
        b = bounds([t - c for c, t in zip(control, treatment, strict=True)])
        row.update(prediction_low=b.prediction_low, prediction_high=b.prediction_high)
    return row


def _fmt(value: float, digits: int = 4) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}g}"


def _mean_sd(values: list[float]) -> tuple[float, float]:
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return math.nan, math.nan
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else math.nan


def _case_table(per_case: dict[str, dict[int, dict[str, float]]], keys: list[tuple[str, str]], time: bool) -> str:
    head = "| case | " + " | ".join(f"{label} | change" for _, label in keys) + (" | fit time (s) |" if time else " |")
    lines = [head, "| --- |" + " ---: | ---: |" * len(keys) + (" ---: |" if time else "")]
    control = {k: _mean_sd([v[k] for v in per_case.get("c1", {}).values()])[0] for k, _ in keys}
    for case in sorted(per_case):
        rows = list(per_case[case].values())
        cells = []
        for key, _ in keys:
            mean, sd = _mean_sd([r[key] for r in rows])
            change = "-" if case == "c1" or not control[key] else f"{100 * (mean - control[key]) / control[key]:+.1f}%"
            cells.append(f"{_fmt(mean)} ± {_fmt(sd, 2)} | {change}")
        cell_time = f" | {_fmt(_mean_sd([r['fit_time_s'] for r in rows])[0], 3)}" if time else ""
        lines.append(f"| {CASE_LABELS[case]} (n={len(rows)}) | " + " | ".join(cells) + cell_time + " |")
    return "\n".join(lines)


def _kfold_table(per_case_fold: dict[str, dict[int, dict[str, float]]], key: str) -> str:
    cases = sorted(per_case_fold)
    folds = sorted({f for v in per_case_fold.values() for f in v})
    lines = [
        "| fold | " + " | ".join(CASE_LABELS[c] for c in cases) + " | change |",
        "| ---: |" + " ---: |" * (len(cases) + 1),
    ]
    rows: list[tuple[str, list[float]]] = [
        (str(f + 1), [per_case_fold[c].get(f, {}).get(key, math.nan) for c in cases]) for f in folds
    ]
    rows.append(("mean", [_mean_sd([per_case_fold[c][g][key] for g in per_case_fold[c]])[0] for c in cases]))
    for name, vals in rows:
        change = f"{100 * (vals[-1] - vals[0]) / vals[0]:+.1f}%" if len(vals) > 1 and vals[0] else "-"
        lines.append(f"| {name} | " + " | ".join(_fmt(v) for v in vals) + f" | {change} |")
    return "\n".join(lines)


def _paired_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| comparison | metric | pairs | conventional | PE-PSO | difference (PE-PSO - conv.) | 95% CI | "
        "relative | sign-flip p |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['study']}, {CASE_LABELS[r['case']]} | {r['label']} | {r['n']} | {_fmt(r['mean_control'])} | "
            f"{_fmt(r['mean_treatment'])} | {_fmt(r['mean_difference'])} | "
            f"[{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}] | {100 * r['relative_change']:+.1f}% | "
            f"{r['p_value']:.3g} |"
        )
    return "\n".join(lines)


def verdicts(paired: list[dict[str, Any]]) -> list[str]:
    """One plain sentence per comparison of the ESA score, read off the 95% interval."""
    lines = []
    for r in paired:
        if r["metric"] not in ("test/esa_score", "val/esa_score"):
            continue
        head = (
            f"- {r['study']}, {CASE_LABELS[r['case']]} vs conventional ({r['n']} pairs): difference "
            f"{_fmt(r['mean_difference'])} ({100 * r['relative_change']:+.1f}%), 95% CI "
            f"[{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}], p = {r['p_value']:.3g}: "
        )
        if math.isnan(r["ci_low"]):
            lines.append(head + "one pair only, no interval: no conclusion.")
        elif r["ci_high"] < 0:
            lines.append(head + "PE-PSO gave a lower error; the interval excludes zero.")
        elif r["ci_low"] > 0:
            lines.append(head + "PE-PSO gave a higher error; the interval excludes zero.")
        else:
            lines.append(head + "no difference detected; the interval includes zero.")
    return lines


def overall_verdict(paired: list[dict[str, Any]]) -> str:
    """One paragraph over every ESA-score comparison: how many intervals exclude zero, which way,
    and the largest improvement any interval still allows (relative to the conventional score)."""
    rows = [r for r in paired if r["metric"] in ("test/esa_score", "val/esa_score") and not math.isnan(r["ci_low"])]
    if not rows:
        return "No comparison has two or more pairs: no conclusion."
    lower = sum(r["ci_high"] < 0 for r in rows)
    higher = sum(r["ci_low"] > 0 for r in rows)
    allowed = max(-r["ci_low"] / r["mean_control"] for r in rows if r["mean_control"])
    smallest_n = min(r["n"] for r in rows)
    if lower == 0 and higher == 0:
        head = (
            f"On this data and budget PE-PSO did not detectably change the ESA score: all {len(rows)} "
            f"95% intervals include zero."
        )
    else:
        head = (
            f"Of {len(rows)} 95% intervals, {lower} exclude zero on the side of PE-PSO (lower ESA score) and "
            f"{higher} on the side of the conventional method; the rest include zero."
        )
    sizes = sorted({r["n"] for r in rows})
    limits = "; ".join(f"with {n} pairs it cannot go below p = {2 / 2**n:.3g}" for n in sizes)
    return (
        f"{head} The largest improvement any interval still allows is {100 * max(allowed, 0.0):.1f}% of the "
        f"conventional method's score. The intervals are per comparison, without a correction for making "
        f"{len(rows)} of them: if PE-PSO changed nothing, about {0.05 * len(rows):.2g} of {len(rows)} would "
        f"still exclude zero by chance, and a Bonferroni reading of the family asks p < {0.05 / len(rows):.2g} "
        f"of each, which the sign-flip test cannot give here ({limits}; "
        f"{smallest_n} pairs being the fewest)."
    )


def metric_by_metric(paired: list[dict[str, Any]], name: Any = None) -> list[str]:
    """Per metric, how many 95% intervals exclude zero and on which side (every metric here is an
    error or a loss: lower is better), naming those that do. ``name(row)`` labels a comparison."""
    name = name or (lambda r: f"{r['study']}, {CASE_LABELS[r['case']]}")
    lines = []
    by_metric: dict[str, list[dict[str, Any]]] = {}
    for r in paired:
        if not math.isnan(r["ci_low"]):
            by_metric.setdefault(r["label"], []).append(r)
    for label, rows in by_metric.items():
        lower = [name(r) for r in rows if r["ci_high"] < 0]
        higher = [name(r) for r in rows if r["ci_low"] > 0]
        text = f"- {label}: {len(rows)} interval{'s' if len(rows) != 1 else ''}; "
        if not lower and not higher:
            text += "all include zero."
        else:
            text += (
                f"{len(lower)} exclude zero with a lower value for the treatment"
                + (f" ({'; '.join(lower)})" if lower else "")
                + f", {len(higher)} with a higher value"
                + (f" ({'; '.join(higher)})" if higher else "")
                + "; the rest include zero."
            )
        lines.append(text)
    return lines


#: The paper's own reported changes, to stand beside a replication's intervals.
PAPER_CHANGES = (
    "The paper's own reported changes (Kamsing et al., Appl. Sci. 2025, PE-PSO against the conventional method, "
    "single runs without intervals): on the test set, starting from COCO weights, -13.1% position and -29.1% "
    "orientation error; starting from the Soyuz_hard weights, -7.8% and -0.3%; mean K-fold position error -1.5%."
)


SECTION_MARK = "<!-- pepso study section: {} -->"
#: The two studies a results page held first, in their order; their figures sit in the page's figure folder itself.
_FIRST_SECTIONS = ("mechanism", "table1")


def _split_sections(text: str) -> tuple[str, dict[str, str]]:
    """(the page's head, {section name: text}) of a page :func:`publish_report` wrote; a page without
    section marks is one study's report, adopted as section "table1" under a new head."""
    prefix, _, _ = SECTION_MARK.partition("{}")
    if prefix not in text:
        return "", {"table1": _demote(text.strip())} if text.strip() else {}
    head, *chunks = text.split(prefix)
    sections = {}
    for chunk in chunks:
        name, _, body = chunk.partition(" -->")
        sections[name.strip()] = body.strip()
    return head.strip(), sections


def _demote(text: str) -> str:
    """Markdown headings one level down (a report's ``#`` title becomes a section's ``##``)."""
    return "\n".join("#" + line if line.startswith("#") else line for line in text.split("\n"))


def publish_report(study_dir: str | Path, page: str | Path, section: str = "table1") -> Path:
    """Puts ``report.md`` into ``page`` (e.g. ``docs/RESULTS.md``) as its section ``section``, the
    figures beside the page.

    A page holds one section per study ("table1", "mechanism", "eq6", ...): publishing replaces its
    own section and keeps the others (a page written before sections existed is kept as "table1");
    the sections other than "mechanism" and "table1" come first, newest studies on top. The figures
    go to ``<page stem>_figures/`` next to the page (``<page stem>_figures/<section>/`` for a section
    other than those two, whose figures could share a file name with theirs) and the links are
    rewritten to point there; nothing else in the report's text changes. The page is written
    atomically.
    """
    import shutil

    from pepso_lightning.files import write_text_atomic

    study, page = Path(study_dir), Path(page)
    report = study / STUDY_REPORT_FILE
    if not report.is_file():
        raise FileNotFoundError(f"{report}: no report to publish; run the study (or --report-only) first")
    figures = page.parent / f"{page.stem.lower()}_figures"
    if section not in _FIRST_SECTIONS:
        figures = figures / section
    figures.mkdir(parents=True, exist_ok=True)
    for png in sorted((study / FIGURES_DIR).glob("*.png")):
        shutil.copyfile(png, figures / png.name)
    link = figures.relative_to(page.parent).as_posix()
    lines = report.read_text().replace(f"]({FIGURES_DIR}/", f"]({link}/").split("\n")
    note = (
        f"*Written by `pepso study --publish` from `{report}`: the numbers are the run's, unedited. "
        "Rebuild with the same command and `--report-only --publish`.*"
    )
    body = _demote("\n".join([lines[0], "", note, *lines[1:]]).strip())
    head, sections = _split_sections(page.read_text()) if page.is_file() else ("", {})
    # A section published for the first time goes on top; a republished one keeps its place.
    sections = sections | {section: body} if section in sections else {section: body, **sections}
    head = head or (
        "# Results\n\nThe published studies, each written by `pepso study --publish` from its run "
        "folders: the PE-PSO mechanism study and the Table 1 study (the paper's protocol)."
    )
    newer = [k for k in sections if k not in _FIRST_SECTIONS]
    order = newer + [k for k in _FIRST_SECTIONS if k in sections]
    text = "\n\n".join([head, *(SECTION_MARK.format(k) + "\n\n" + sections[k] for k in order)]) + "\n"
    write_text_atomic(page, text)
    return page


def plot_first_epoch(runs: Sequence[RunSpec], study_dir: Path, path: Path, init: str, seed: int) -> bool:
    """Figure 3: per-batch training losses of the first epoch, one line per case; False when no run
    of ``init`` and ``seed`` recorded its batches (the figure is written empty)."""
    keys = [("loss", "total loss"), ("loss_position", "position loss"), ("loss_orientation", "orientation loss")]
    drawn = False
    with figure(path, ncols=3, figsize=(12.6, 3.4)) as (fig, axes):
        for spec in runs:
            file = study_run_dir(study_dir, spec.run_id) / BATCH_LOSSES_FILE
            if spec.kind != "grid" or spec.init != init or spec.seed != seed or not file.is_file():
                continue
            records = [r for r in json.loads(file.read_text())["records"] if r["epoch"] == 0]
            for ax, (key, _) in zip(axes, keys, strict=True):
                ax.plot([r["batch"] for r in records], [r[key] for r in records], lw=1, label=CASE_LABELS[spec.case])
            drawn = True
        for ax, (_, label) in zip(axes, keys, strict=True):
            panel(ax, label, "batch (first epoch)", fontsize=10)
        legend(axes[0], fontsize=7)
        fig.suptitle(f"first-epoch training losses per batch ({INIT_LABELS[init]}, seed {seed})", fontsize=10)
    return drawn


def plot_epochs(preset: StudyPreset, runs: Sequence[RunSpec], results: dict[str, dict[str, Any]], path: Path) -> None:
    """Figure 4: training losses per epoch per case (mean over seeds), one row per initialisation."""
    keys = TRAIN_KEYS[:3]
    rows = len(preset.inits)
    with figure(path, nrows=rows, ncols=3, figsize=(12.6, 3.2 * rows), squeeze=False) as (_, axes):
        for row, init in enumerate(preset.inits):
            for case in preset.cases:
                specs = [
                    s for s in runs if s.kind == "grid" and (s.init, s.case) == (init, case) and s.run_id in results
                ]
                for col, (key, _label) in enumerate(keys):
                    per_epoch: dict[float, list[float]] = {}
                    for s in specs:
                        for r in results[s.run_id]["epochs"]:
                            if key in r and r[key] is not None:
                                per_epoch.setdefault(r["epoch"] + 1, []).append(float(r[key]))
                    if per_epoch:
                        xs = sorted(per_epoch)
                        means = [statistics.fmean(per_epoch[x]) for x in xs]
                        axes[row][col].plot(xs, means, marker="o", ms=3, label=CASE_LABELS[case])
            for col, (_, label) in enumerate(keys):
                panel(axes[row][col], f"{label}, {INIT_LABELS[init]}", "epoch", fontsize=9)
            legend(axes[row][0], fontsize=7)


def _header(preset: StudyPreset, runs: Sequence[RunSpec], summary: dict[str, Any], invocation: Invocation) -> list[str]:
    missing = f"; missing: {', '.join(summary['missing'])}" if summary["missing"] else ""
    finished = len(runs) - len(summary["missing"])
    facts = [
        f"Runs finished: {finished} of {len(runs)}{missing}.",
        f"Seeds: {', '.join(map(str, preset.seeds))}; {preset.epochs} epochs x "
        f"{preset.limit_train_batches or 'all'} batches; {preset.n_images} synthetic easy images "
        f"(hard pretraining: {preset.pretrain_epochs} epochs on the hard variant).",
        f"Overrides of every run: `{' '.join(preset.base_overrides) or '(none)'}`.",
    ]
    head = report_head(f"PE-PSO study, preset `{preset.name}`", invocation, facts, "the last invocation that made runs")
    return head + [
        "Each case's value is the mean ± standard deviation over seeds; *change* is relative to case 1. "
        "Paired statistics: PE-PSO minus conventional per seed (or fold), mean difference, 95% t interval, "
        "two-sided sign-flip permutation p-value (exact; the smallest possible value with n pairs is "
        "2/2^n). Negative differences mean lower error for PE-PSO.",
        "",
    ]


def _tables(preset: StudyPreset, summary: dict[str, Any], baseline: dict[str, float] | None) -> list[str]:
    parts: list[str] = []
    table_no = {"user": (2, 5), "hard": (3, 6)}
    for init in preset.inits:
        per_case = summary["grid"].get(init, {})
        if not per_case:
            continue
        train_no, test_no = table_no[init]
        parts += [
            f"## Table {train_no} analogue: training, means over epochs; {INIT_LABELS[init]}",
            "",
            _case_table(per_case, TRAIN_KEYS, time=True),
            "",
            f"## Table {test_no} analogue: test set; {INIT_LABELS[init]}",
            "",
            _case_table(per_case, TEST_KEYS + score_keys(preset.score, "test"), time=False),
            "",
        ]
    if baseline:
        parts += [
            "Constant guess (mean training position and attitude) on the same test set: position "
            f"{baseline['test/position_error_m']:.4g} m, orientation {baseline['test/orientation_error_deg']:.4g} "
            f"deg, ESA score {baseline['test/esa_score']:.4g}.",
            "",
        ]
    if summary["kfold"]:
        parts += [
            f"## Tables 7-9 analogue: {preset.kfold_folds}-fold cross-validation over {preset.kfold_n_images} "
            f"images, {preset.kfold_epochs} epochs, held-out fold after the last epoch",
            "",
        ]
        for (key, label), no in zip(KFOLD_KEYS, (7, 8, 9), strict=True):
            parts += [f"### Table {no} analogue: {label}", "", _kfold_table(summary["kfold"], key), ""]
    return parts


def _verdict(paired: list[dict[str, Any]]) -> list[str]:
    if not paired:
        return []
    return [
        "## Paired statistics: PE-PSO minus conventional",
        "",
        _paired_table(paired),
        "",
        "## Verdict (ESA score: test set, or held-out fold)",
        "",
        overall_verdict(paired),
        "",
        *verdicts(paired),
        "",
        "What the intervals show, metric by metric (PE-PSO minus conventional; a lower value is better "
        "for every metric):",
        "",
        *metric_by_metric(paired),
        "",
        PAPER_CHANGES,
        "",
        *paper_beside_us(paired),
        "",
        "Caveats: the five K-fold folds share most of their training data, so their differences are not "
        "independent pairs and the K-fold intervals are too narrow; every test-set inference here is "
        "conditional on one rendered test set.",
        "",
    ]


#: The paper's reported changes of its case 3 (w = 0.3), each a single run: (study, metric, change).
PAPER_CASE3 = (
    ("user init", "test/position_error_m", -0.131),
    ("user init", "test/orientation_error_deg", -0.291),
    ("hard init", "test/position_error_m", -0.078),
    ("hard init", "test/orientation_error_deg", -0.003),
    ("K-fold", "val/position_error_m", -0.015),
)


def prediction_reading(change: float, row: dict[str, Any]) -> str:
    """A single run's relative ``change`` against the 95% prediction interval of one new pair of
    ``row`` (relative to its control's mean), in words."""
    low, high = (row[k] / row["mean_control"] for k in ("prediction_low", "prediction_high"))
    inside = "inside" if low <= change <= high else "outside"
    return (
        f"the paper's {100 * change:+.1f}% is {inside} our 95% prediction interval for one paired run, "
        f"[{100 * low:+.1f}%, {100 * high:+.1f}%] ({row['n']} pairs)."
    )


def paper_beside_us(paired: list[dict[str, Any]]) -> list[str]:
    """Like with like: each of the paper's single-run changes beside our 95% prediction interval of one
    paired run's change (relative to our conventional mean), for case 3."""
    lines = []
    for study, metric, change in PAPER_CASE3:
        row = next((r for r in paired if (r["study"], r["case"], r["metric"]) == (study, "c3", metric)), None)
        if row is None or "prediction_low" not in row or not row["mean_control"]:
            continue
        lines.append(f"- {study}, {row['label']}: {prediction_reading(change, row)}")
    if not lines:
        return []
    head = (
        "The paper's changes are single runs, our intervals above are for a mean of pairs; like with like, "
        "each of its case-3 changes beside the 95% prediction interval of one new paired run's change:"
    )
    return [head, "", *lines]


def figure_lines(caption: str, alt: str, name: str) -> list[str]:
    """A report's lines showing ``figures/<name>`` under ``caption``."""
    return [caption, "", f"![{alt}]({FIGURES_DIR}/{name})"]


def _figures(preset: StudyPreset, runs: Sequence[RunSpec], results: dict[str, Any], study: Path) -> list[str]:
    """Draws Figures 3-5 into ``study/figures`` and returns the report's lines that show them."""
    figures = study / FIGURES_DIR
    parts = ["## Figures", ""]
    if preset.inits and preset.seeds:
        if plot_first_epoch(runs, study, figures / FIRST_EPOCH_FIGURE, preset.inits[0], preset.seeds[0]):
            parts += figure_lines(
                "Figure 3 analogue, per-batch training losses in the first epoch "
                "(recorded by the study's `BatchLossRecorder`):",
                "first-epoch losses",
                FIRST_EPOCH_FIGURE,
            ) + [""]
    plot_epochs(preset, runs, results, figures / EPOCHS_FIGURE)
    parts += figure_lines(
        "Figure 4 analogue, training losses per epoch (mean over seeds):", "losses per epoch", EPOCHS_FIGURE
    ) + [""]
    pso_case = "c3" if "c3" in preset.cases else next((c for c in preset.cases if c != "c1"), None)
    if pso_case and preset.inits:
        history = pso_history_path(study_run_dir(study, f"{preset.inits[0]}/{pso_case}/seed{preset.seeds[0]}"))
        if history.is_file():
            plot_slack(history, figures / SLACK_FIGURE)
            parts += figure_lines(
                f"Figure 5 analogue, slack values of particles at 25/50/75% of the batches "
                f"({CASE_LABELS[pso_case]}, seed {preset.seeds[0]}):",
                "slack",
                SLACK_FIGURE,
            ) + [""]
    return parts


def write_report(preset: StudyPreset, runs: Sequence[RunSpec], study_dir: str | Path, invocation: Invocation) -> Path:
    """Writes ``summary.json``, the figures and ``report.md`` into ``study_dir``; returns the report path."""
    study = Path(study_dir)
    results = load_results(runs, study)
    summary = summarise(preset, runs, results)
    parts = _header(preset, runs, summary, invocation) + _tables(preset, summary, invocation.baseline)
    parts += _verdict(summary["paired"]) + _figures(preset, runs, results, study)
    return write_study_files(study, {"preset": preset.name, "summary": summary, **invocation.record()}, parts)
