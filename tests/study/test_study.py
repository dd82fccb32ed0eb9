"""The study end to end at the tiny preset, its plan, presets and command line."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from pepso_lightning.cli.study import main
from pepso_lightning.errors import InputError
from pepso_lightning.study import get_preset, plan_runs, run_study
from pepso_lightning.study.presets import StudyPreset
from pepso_lightning.study.protocol import configured_preset
from pepso_lightning.study.runner import compose_run_config


def test_plan_enumerates_the_protocol(tmp_path):
    preset = get_preset("tiny").replace(cases=("c1", "c2", "c3"), seeds=(0, 1, 2), kfold_folds=3)
    runs = plan_runs(preset, tmp_path)
    ids = [r.run_id for r in runs]
    assert ids[0] == "pretrain_hard"
    assert len(ids) == len(set(ids)) == 1 + 3 * 3 * 2 + 2 * 3
    assert {r.fold for r in runs if r.kind == "kfold"} == {0, 1, 2}
    for spec in runs:
        cfg = compose_run_config(spec.overrides)
        assert int(cfg.seed) == spec.seed
        if spec.case == "c1":
            assert "_target_" not in (cfg.pso or {})  # conventional: no PSO callback
        else:
            omega = {"c2": 0.5, "c3": 0.3}[spec.case]
            assert cfg.pso.omega == omega and cfg.pso.omega_damp == 0.5
            assert list(cfg.pso.fitness_keys) == ["loss", "loss_position", "loss_orientation"]  # Eq. 5
        if spec.kind == "kfold":
            assert cfg.data.num_folds == 3 and cfg.data.fold == spec.fold and not cfg.run_test
        if spec.kind == "pretrain":
            assert cfg.data.synthetic_variant == "hard"
        elif spec.init == "hard":
            assert cfg.model.weights == str(tmp_path.resolve() / "runs" / "pretrain_hard" / "hard_pretrained.ckpt")
        else:
            assert cfg.model.weights is None and cfg.data.synthetic_variant == "easy"


def test_cpu_preset_follows_the_demo_config():
    from pepso_lightning.runs.demo import DemoConfig

    demo = DemoConfig.load()
    preset = get_preset("cpu")
    cfg = compose_run_config(plan_runs(preset, "/tmp/unused")[1].overrides)
    assert cfg.model.backbone == demo.backbone and cfg.model.num_bins == demo.num_bins
    assert list(cfg.model.image_size) == list(demo.image_size) and cfg.data.batch_size == demo.batch_size
    assert list(cfg.data.synthetic_depth_range) == list(demo.depth_range)
    assert cfg.data.synthetic_max_angle_deg == demo.max_angle_deg
    # every model setting of the demo reaches the study's runs
    for name in ("beta", "lr", "lr_scheduler", "bottleneck_batch_norm", "position_weight", "orientation_weight"):
        assert cfg.model[name] == getattr(demo, name), name
    paper = compose_run_config(plan_runs(get_preset("paper"), "/tmp/unused")[1].overrides)
    assert paper.model.backbone == "resnet50" and list(paper.model.image_size) == [640, 480]
    assert paper.trainer.max_epochs == 100 and paper.trainer.limit_train_batches == 1000
    # the paper (and URSONet) start from COCO weights: a COCO detector's ResNet-50 body, not ImageNet's
    assert paper.model.weights == "MaskRCNN_ResNet50_FPN_Weights.COCO_V1"


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(cases=("c2", "c3")), "c1"),
        (dict(cases=("c1", "c9")), "cases must be among"),
        (dict(inits=("coco",)), "inits"),
        (dict(seeds=(1, 1)), "seeds"),
        (dict(kfold_folds=1), "kfold_folds"),
        (dict(epochs=0), "epochs must be >= 1"),
    ],
)
def test_preset_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        StudyPreset(name="x", **changes)
    with pytest.raises(ValueError, match="preset must be one of"):
        get_preset("huge")


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    messages = []
    for argv in (
        ["--preset", "tiny", "--out", str(tmp_path), "--cases", "c3"],
        ["--preset", "tiny", "--out", str(tmp_path), "--jobs", "0"],
        ["--preset", "tiny", "--out", str(tmp_path), "--seeds", "1", "1"],
        ["--preset", "nope", "--out", str(tmp_path)],
    ):
        with pytest.raises(InputError) as info:  # the dispatcher prints it as one line, exit 2
            main(argv)
        messages.append(str(info.value))
    assert any("c1" in m for m in messages)


def test_tiny_study_end_to_end_and_resume(tmp_path):
    study, cache = tmp_path / "study", tmp_path / "cache"
    assert main(["--preset", "tiny", "--out", str(study), "--cache-dir", str(cache)]) == 0
    preset = get_preset("tiny")
    runs = plan_runs(preset, study)
    for spec in runs:
        assert (study / "runs" / spec.run_id / "result.json").is_file(), spec.run_id
    # the hard-initialised runs started from the pretraining checkpoint
    config = (study / "runs" / "hard" / "c3" / "seed0" / "config.yaml").read_text()
    assert "hard_pretrained.ckpt" in config and (study / "runs" / "pretrain_hard" / "hard_pretrained.ckpt").is_file()
    for name in ("fig3_first_epoch_losses.png", "fig4_losses_per_epoch.png", "fig5_slack.png"):
        assert (study / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (study / "report.md").read_text()
    for heading in (
        "Table 2 analogue",
        "Table 3 analogue",
        "Table 5 analogue",
        "Table 6 analogue",
        "Table 7 analogue",
        "Table 9 analogue",
        "Paired statistics",
        "Constant guess",
    ):
        assert heading in report
    summary = json.loads((study / "summary.json").read_text())["summary"]
    assert summary["missing"] == []
    paired = {(p["study"], p["metric"]): p for p in summary["paired"]}
    test_pair = paired[("user init", "test/position_error_m")]
    assert test_pair["n"] == 2 and test_pair["paired_by"] == "seed"
    c1 = [json.loads((study / "runs" / "user" / "c1" / f"seed{s}" / "result.json").read_text())["test"] for s in (0, 1)]
    c3 = [json.loads((study / "runs" / "user" / "c3" / f"seed{s}" / "result.json").read_text())["test"] for s in (0, 1)]
    expected = sum(b["test/position_error_m"] - a["test/position_error_m"] for a, b in zip(c1, c3, strict=True)) / 2
    assert test_pair["mean_difference"] == pytest.approx(expected)
    assert paired[("K-fold", "val/esa_score")]["n"] == 2
    # first-epoch per-batch losses: one record per training batch
    records = json.loads((study / "runs" / "user" / "c3" / "seed0" / "batch_losses.json").read_text())["records"]
    assert [r["batch"] for r in records] == [0, 1, 2] and all(r["epoch"] == 0 for r in records)

    assert "Machine: " in report and "logical cores" in report
    # every run says which code made it, and the report groups the runs by it (a study made in parts)
    provenance = json.loads((study / "runs" / "user" / "c3" / "seed0" / "provenance.json").read_text())
    assert provenance["code"].startswith("pepso-lightning ") and provenance["seconds"] > 0
    assert provenance["torch_threads"] == 1 and "logical cores" in provenance["machine"]
    assert f"- {provenance['code']}: 13 runs (" in report and "user/c3 seeds 0-1" in report
    assert f"Command: `pepso study --preset tiny --out {study} --cache-dir {cache}`" in report
    recorded = json.loads((study / "summary.json").read_text())
    # report-only keeps what the invocation that made the runs recorded, and publishes the page
    page = tmp_path / "docs" / "RESULTS.md"
    assert (
        main(
            [
                "--preset",
                "tiny",
                "--out",
                str(study),
                "--cache-dir",
                str(cache),
                "--report-only",
                "--publish",
                str(page),
            ]
        )
        == 0
    )
    rebuilt = (study / "report.md").read_text()
    assert f"Wall time of the last invocation that made runs: {recorded['wall_time_s']:.0f} s" in rebuilt
    assert recorded["machine"].endswith("(load average at the start of the runs)") and recorded["machine"] in rebuilt
    assert f"Command: `pepso study --preset tiny --out {study} --cache-dir {cache}`" in rebuilt
    published = page.read_text()
    assert published.startswith("# Results\n")
    section = published.split("<!-- pepso study section: table1 -->\n\n", 1)[1]
    assert section.startswith("## PE-PSO study, preset `tiny`\n\n*Written by `pepso study --publish`")
    # the report's text, its headings one level down (a section of the page), figure links rewritten
    expected = rebuilt.replace("](figures/", "](results_figures/").split("\n", 1)[1]
    expected = "\n".join("#" + line if line.startswith("#") else line for line in expected.split("\n"))
    assert section.split("\n", 4)[4] == expected.strip() + "\n"
    assert "](results_figures/fig5_slack.png)" in page.read_text()
    assert (page.parent / "results_figures" / "fig4_losses_per_epoch.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(page.parent.glob("*.tmp"))

    # resume: an interrupted run (no result.json) is made again, the others are skipped
    (study / "runs" / "user" / "c3" / "seed1" / "result.json").unlink()
    log: list[str] = []
    run_study("tiny", study, cache_dir=cache, log=log.append)
    assert any("12 of 13 runs already finished" in line for line in log)
    assert sum(line.startswith("[") for line in log) == 1
    # the resuming invocation made one of the 13 runs, and its report says the study was made in parts
    assert "The invocation stated above made 1 of the 13 finished runs" in (study / "report.md").read_text()
    # a run without its record (made by code that kept none) is counted apart
    (study / "runs" / "user" / "c1" / "seed0" / "provenance.json").unlink()
    assert main(["--preset", "tiny", "--out", str(study), "--cache-dir", str(cache), "--report-only"]) == 0
    rebuilt = (study / "report.md").read_text()
    assert ": 12 runs (" in rebuilt and "- no provenance record: 1 run (user/c1 seed 0)" in rebuilt
    again = json.loads((study / "runs" / "user" / "c3" / "seed1" / "result.json").read_text())["test"]
    assert again["test/position_error_m"] == pytest.approx(c3[1]["test/position_error_m"], rel=1e-6)  # same seed


@pytest.mark.slow
def test_two_worker_processes(tmp_path):
    run_study("tiny", tmp_path / "study", cache_dir=tmp_path / "cache", jobs=2, seeds=[0, 1], log=lambda line: None)
    summary = json.loads((tmp_path / "study" / "summary.json").read_text())["summary"]
    assert summary["missing"] == []


def test_print_commands_lists_every_run_as_a_sweep_command(tmp_path, capsys):
    assert main(["--preset", "tiny", "--out", str(tmp_path), "--print-commands", "--seeds", "0", "1", "2"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    lines = [line for line in printed if not line.startswith("#")]
    runs = plan_runs(get_preset("tiny").replace(seeds=(0, 1, 2)), tmp_path)
    assert len(lines) == len(runs)
    folders = [line.rsplit("hydra.run.dir=", 1)[1] for line in lines]
    assert all(line.startswith("python -m pepso_lightning.cli sweep ") for line in lines)
    assert sorted(folders) == sorted(str(tmp_path.resolve() / "runs" / s.run_id) for s in runs)
    # Two phases: the runs that load hard_pretrained.ckpt come after a comment that says to wait, and
    # the pretraining run (in phase 1) is the one that writes it.
    marker = next(i for i, line in enumerate(printed) if line.startswith("# phase 2 of 2"))
    before, after = printed[:marker], printed[marker + 1 :]
    assert all("/runs/hard/" in line for line in after if not line.startswith("#"))
    assert not any("/runs/hard/" in line for line in before)
    (pretrain,) = [line for line in before if "pretrain_hard" in line and not line.startswith("#")]
    ckpt = tmp_path.resolve() / "runs" / "pretrain_hard" / "hard_pretrained.ckpt"
    assert "save_weights=" in pretrain and str(ckpt) in pretrain
    assert printed[-1].startswith("# then the report: pepso study ") and printed[-1].endswith("--report-only")
    assert not (tmp_path / "runs").exists()  # printing runs nothing


def test_verdicts_read_the_interval():
    from pepso_lightning.study.report import verdicts

    base = dict(
        study="user init",
        case="c3",
        metric="test/esa_score",
        n=3,
        mean_difference=-0.1,
        relative_change=-0.1,
        p_value=0.25,
    )
    rows = [
        dict(base, ci_low=-0.2, ci_high=-0.01),
        dict(base, ci_low=0.01, ci_high=0.2),
        dict(base, ci_low=-0.2, ci_high=0.1),
        dict(base, ci_low=float("nan"), ci_high=float("nan"), n=1),
        dict(base, metric="test/position_error_m", ci_low=-1.0, ci_high=-0.5),
    ]
    lines = verdicts(rows)
    assert len(lines) == 4  # only ESA-score rows
    assert "lower error" in lines[0] and "higher error" in lines[1]
    assert "no difference detected" in lines[2] and "no conclusion" in lines[3]


def test_overall_verdict_counts_intervals_and_states_the_limits():
    from pepso_lightning.study.report import overall_verdict

    base = dict(
        study="user init",
        case="c3",
        metric="test/esa_score",
        n=3,
        mean_difference=0.0,
        mean_control=0.5,
        relative_change=0.0,
        p_value=0.5,
    )
    none = overall_verdict([dict(base, ci_low=-0.02, ci_high=0.03), dict(base, ci_low=-0.01, ci_high=0.01, n=5)])
    assert "did not detectably change" in none and "all 2 95% intervals include zero" in none
    assert "still allows is 4.0%" in none and "cannot go below p = 0.25" in none
    assert "with 5 pairs it cannot go below p = 0.0625" in none  # the K-fold limit beside the seeds'
    assert "about 0.1 of 2 would still exclude zero by chance" in none and "p < 0.025" in none
    some = overall_verdict(
        [
            dict(base, ci_low=-0.1, ci_high=-0.05),
            dict(base, ci_low=0.01, ci_high=0.02),
            dict(base, metric="test/position_error_m", ci_low=-1.0, ci_high=-0.5),
        ]
    )
    assert "Of 2 95% intervals, 1 exclude zero on the side of PE-PSO" in some and "1 on the side of the conv" in some
    assert "still allows is 20.0%" in some
    assert "no conclusion" in overall_verdict([dict(base, n=1, ci_low=float("nan"), ci_high=float("nan"))])


def test_metric_by_metric_names_the_intervals_that_exclude_zero():
    from pepso_lightning.study.report import metric_by_metric

    base = dict(
        study="hard init", case="c4", n=3, mean_difference=0.0, mean_control=1.0, relative_change=0.0, p_value=0.25
    )
    lines = metric_by_metric(
        [
            dict(base, metric="test/position_error_m", label="position error (m)", ci_low=0.005, ci_high=0.05),
            dict(base, case="c2", metric="test/position_error_m", label="position error (m)", ci_low=-0.1, ci_high=0.1),
            dict(base, metric="test/esa_score", label="ESA score", ci_low=-0.02, ci_high=0.03),
            dict(base, metric="test/esa_score", label="ESA score", n=1, ci_low=float("nan"), ci_high=float("nan")),
        ]
    )
    assert lines == [
        "- position error (m): 2 intervals; 0 exclude zero with a lower value for the treatment, 1 with a higher "
        "value (hard init, 4: PE-PSO w=0.2, w_damp=0.5); the rest include zero.",
        "- ESA score: 1 interval; all include zero.",
    ]


def test_publish_replaces_its_own_section_and_keeps_the_others(tmp_path):
    from pepso_lightning.study.report import publish_report

    page = tmp_path / "RESULTS.md"
    page.write_text("# PE-PSO study, preset `cpu`\n\nold table 1 numbers\n")  # a page from before sections
    for name, text in (("mech", "# PE-PSO mechanism study\n\nmechanism v1\n"), ("t1", "# PE-PSO study\n\nnew t1\n")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "report.md").write_text(text)
    publish_report(tmp_path / "mech", page, section="mechanism")
    first = page.read_text()
    assert first.index("mechanism v1") < first.index("old table 1 numbers")  # adopted as "table1", kept
    assert "## PE-PSO study, preset `cpu`" in first and "## PE-PSO mechanism study" in first
    publish_report(tmp_path / "t1", page, section="table1")
    second = page.read_text()
    assert "mechanism v1" in second and "new t1" in second and "old table 1 numbers" not in second
    (tmp_path / "mech" / "report.md").write_text("# PE-PSO mechanism study\n\nmechanism v2\n")
    publish_report(tmp_path / "mech", page, section="mechanism")
    third = page.read_text()
    assert "mechanism v2" in third and "mechanism v1" not in third and "new t1" in third
    assert third.count("<!-- pepso study section:") == 2


def test_a_third_study_gets_its_own_section_and_figure_folder(tmp_path):
    # The eq6 study is a mechanism preset whose report draws a figure of the mechanism study's name:
    # publishing it must replace neither the mechanism section nor its figure.
    from pepso_lightning.study.protocol import StudyRequest
    from pepso_lightning.study.report import publish_report

    page = tmp_path / "docs" / "RESULTS.md"
    page.parent.mkdir()
    for name, text, pixels in (("mech", "mechanism v1", b"mech png"), ("eq6", "eq6 v1", b"eq6 png")):
        (tmp_path / name / "figures").mkdir(parents=True)
        (tmp_path / name / "report.md").write_text(f"# {name} study\n\n{text}\n\n![esa](figures/by_seed.png)\n")
        (tmp_path / name / "figures" / "by_seed.png").write_bytes(pixels)
    assert [StudyRequest(n, tmp_path).published_section for n in ("mechanism", "eq6", "cpu")] == [
        "mechanism",
        "eq6",
        "table1",
    ]
    publish_report(tmp_path / "mech", page, section="mechanism")
    publish_report(tmp_path / "eq6", page, section="eq6")
    text = page.read_text()
    assert "mechanism v1" in text and "eq6 v1" in text and text.count("<!-- pepso study section:") == 2
    assert text.index("eq6 v1") < text.index("mechanism v1")  # the newer study on top
    assert "](results_figures/eq6/by_seed.png)" in text and "](results_figures/by_seed.png)" in text
    assert (page.parent / "results_figures" / "by_seed.png").read_bytes() == b"mech png"
    assert (page.parent / "results_figures" / "eq6" / "by_seed.png").read_bytes() == b"eq6 png"
    # Republished, a section keeps its place.
    (tmp_path / "mech" / "report.md").write_text("# mech study\n\nmechanism v2\n")
    publish_report(tmp_path / "mech", page, section="mechanism")
    again = page.read_text()
    assert "mechanism v1" not in again and again.index("eq6 v1") < again.index("mechanism v2")
    # A study published later still goes on top of the earlier ones.
    (tmp_path / "later").mkdir()
    (tmp_path / "later" / "report.md").write_text("# later study\n\nlater v1\n")
    publish_report(tmp_path / "later", page, section="later")
    assert page.read_text().index("later v1") < page.read_text().index("eq6 v1")


def test_publish_needs_a_report(tmp_path):
    from pepso_lightning.study.report import publish_report

    with pytest.raises(FileNotFoundError, match="report.md"):
        publish_report(tmp_path / "nothing", tmp_path / "RESULTS.md")
    assert not (tmp_path / "RESULTS.md").exists()


def test_extra_overrides_reach_every_run(tmp_path, capsys):
    assert main(["--preset", "tiny", "--out", str(tmp_path), "--print-commands", "--", "model.lr=0.005"]) == 0
    lines = [line for line in capsys.readouterr().out.strip().splitlines() if not line.startswith("#")]
    assert lines and all(" model.lr=0.005 " in line for line in lines)
    hard = [line for line in lines if "runs/hard/" in line]
    assert hard and all("hard_pretrained.ckpt" in line for line in hard)
    with pytest.raises(InputError, match=r"override must be KEY=VALUE \(e.g. trainer.max_epochs=1\), got 'model.lr'"):
        main(["--preset", "tiny", "--out", str(tmp_path), "--", "model.lr"])


def test_user_overrides_win_over_the_preset_budget(tmp_path, capsys):
    assert (
        main(
            [
                "--preset",
                "tiny",
                "--out",
                str(tmp_path),
                "--print-commands",
                "--",
                "trainer.max_epochs=1",
                "trainer.limit_train_batches=3",
            ]
        )
        == 0
    )
    runs = plan_runs(
        configured_preset("tiny", overrides=["trainer.max_epochs=1", "trainer.limit_train_batches=3"]), tmp_path
    )
    for spec in (runs[0], runs[-1]):
        cfg = compose_run_config(spec.overrides)
        assert cfg.trainer.max_epochs == 1 and cfg.trainer.limit_train_batches == 3
    # model.weights is the "user" initialisation: the hard-init runs still start from the pretraining.
    hard = [
        s for s in plan_runs(configured_preset("tiny", overrides=["model.weights=/w.pt"]), tmp_path) if s.needs_pretrain
    ]
    assert "hard_pretrained.ckpt" in str(compose_run_config(hard[0].overrides).model.weights)


@pytest.mark.parametrize("override", ["seed=3", "case=c2", "pso.omega=0.4", "data.fold=1", "hydra.run.dir=x"])
def test_overrides_of_what_the_study_varies_are_refused(tmp_path, override, capsys):
    from pepso_lightning import cli

    assert cli.main(["study", "--preset", "tiny", "--out", str(tmp_path), "--print-commands", "--", override]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"pepso study: error: override {override!r}: the study sets") and "\n" not in err


def test_study_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    from pepso_lightning import cli

    assert (
        cli.main(["study", "--preset", "tiny", "--out", str(tmp_path), "--print-commands", "--", "model.no_such_key=1"])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.startswith("pepso study: error: ") and "model.no_such_key" in err and "\n" not in err
    (tmp_path / "file").write_text("")
    assert cli.main(["study", "--preset", "tiny", "--out", str(tmp_path / "file")]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.slow
def test_printed_commands_run_in_their_order_and_report(tmp_path):
    """The printed commands, run one after the other in a shell as a launcher would, make every run
    (the hard-init ones load the checkpoint that the pretraining run wrote) and the report."""
    import os
    import subprocess
    import sys

    out = tmp_path / "study"
    env = {**os.environ, "PEPSO_CACHE": str(tmp_path / "cache")}
    args = ["--preset", "tiny", "--out", str(out), "--seeds", "0", "--cases", "c1", "c3"]
    printed = subprocess.run(
        [sys.executable, "-m", "pepso_lightning.cli", "study", *args, "--print-commands"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    ).stdout
    script = "set -e\n" + printed.replace("python -m", f"{sys.executable} -m")
    proc = subprocess.run(["bash", "-c", script], capture_output=True, text=True, env=env, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "runs" / "pretrain_hard" / "hard_pretrained.ckpt").is_file()
    assert json.loads((out / "runs" / "hard" / "c3" / "seed0" / "result.json").read_text())["test"]
    report = subprocess.run(
        [sys.executable, "-m", "pepso_lightning.cli", "study", *args, "--report-only"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert report.returncode == 0, report.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["summary"]["missing"] == []


def test_the_papers_single_runs_stand_beside_a_prediction_interval():
    from pepso_lightning.study.report import _paired_row, paper_beside_us

    # conventional 10, 12, 14 and PE-PSO 9, 12, 13: differences -1, 0, -1 (mean -2/3, sd 0.57735); the
    # 95% prediction interval of one more difference is mean -+ t(0.975, 2) sd sqrt(1 + 1/3), t = 4.302653
    row = {"study": "user init", "case": "c3", "metric": "test/position_error_m", "label": "position error (m)"}
    row |= _paired_row([10.0, 12.0, 14.0], [9.0, 12.0, 13.0])
    half = 4.302653 * 0.5773503 * math.sqrt(4 / 3)
    assert row["prediction_low"] == pytest.approx(-2 / 3 - half, abs=1e-5)
    (head, _, line) = paper_beside_us([row])
    low, high = 100 * (-2 / 3 - half) / 12, 100 * (-2 / 3 + half) / 12
    assert line == (
        f"- user init, position error (m): the paper's -13.1% is inside our 95% prediction interval for one "
        f"paired run, [{low:+.1f}%, {high:+.1f}%] (3 pairs)."
    )
    narrow = {**row, "prediction_low": -0.1, "prediction_high": 0.1}  # +-0.8% of 12
    assert "is outside our 95% prediction interval" in paper_beside_us([narrow])[-1]


def test_a_presets_training_batches_are_its_grid_and_its_pretraining():
    # By hand: 2 cases x 2 seeds x 2 inits x 3 epochs = 24 epochs, plus 5 epochs of hard pretraining, x 7 batches.
    preset = StudyPreset(name="x", cases=("c1", "c3"), seeds=(0, 1), epochs=3, pretrain_epochs=5, limit_train_batches=7)
    assert preset.grid_training_batches() == (24 + 5) * 7
    # without the hard initialisation there is no pretraining: 2 x 2 x 1 x 3 = 12 epochs
    assert dataclasses.replace(preset, inits=("user",)).grid_training_batches() == 12 * 7
    with pytest.raises(ValueError, match="limit_train_batches=None"):
        dataclasses.replace(preset, limit_train_batches=None).grid_training_batches()
