"""``pepso study``: the paper's protocol on synthetic Soyuz data, in one command.

    pepso study --preset tiny --out runs/study-tiny            # seconds: a check
    pepso study --preset cpu --out runs/study-cpu              # under an hour on 2 cores
    pepso study --preset paper --out runs/study-paper          # the paper's budget, on a GPU
    pepso study --preset cpu --out runs/study-cpu --seeds 0 1 2 3 --jobs 2
    pepso study --preset cpu --out runs/study-cpu -- model.weights=IMAGENET1K_V1   # any Hydra override

Re-running the same command resumes: finished runs (those with ``result.json``) are skipped, and
the report is rebuilt from every run folder. ``--report-only`` only rebuilds the report;
``--publish docs/RESULTS.md`` also copies it, with its figures, to a page.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from pepso_lightning.errors import InputError
from pepso_lightning.study.mechanism import ARM_KEYS, ARMS, MECHANISM_PRESETS, MechanismPreset, get_mechanism_preset
from pepso_lightning.study.presets import CASE_LABELS, PRESETS, StudyPreset, get_preset

__all__ = ["main", "run_study"]


#: Override keys the study sets itself, per run: a user value would silently make the runs equal.
STUDY_KEYS = {
    "seed": "--seeds",
    "case": "--cases",
    "pso": "--cases",
    "data.seed": "--seeds",
    "data.fold": "the K-fold plan",
    "data.num_folds": "the K-fold plan",
    "data.split": "the K-fold plan",
    "data.split_fractions": "the K-fold plan",
    "data.synthetic_variant": "the easy/hard plan",
    "data.synthetic_n": "the preset",
    "run_test": "the K-fold plan",
    "monitor": "the K-fold plan",
    "save_weights": "the hard pretraining",
}


def override_key(override: str) -> str:
    """``trainer.max_epochs`` of ``trainer.max_epochs=1`` (also ``+key=``, ``++key=``, ``~key``)."""
    return override.split("=", 1)[0].lstrip("+~").strip()


def split_overrides(overrides: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(those for every run's base, those applied last); refuses keys the study varies itself."""
    base: list[str] = []
    last: list[str] = []
    for override in overrides:
        if "=" not in override:
            raise InputError(f"override {override!r}: expected KEY=VALUE (e.g. trainer.max_epochs=1)")
        key = override_key(override)
        owner = next((v for k, v in STUDY_KEYS.items() if key == k or key.startswith(k + ".")), None)
        if owner is not None or key.startswith("hydra."):
            raise InputError(
                f"override {override!r}: the study sets {key} itself for each run "
                f"({owner or 'hydra: one folder per run'}); change it there, or run `pepso sweep`"
            )
        (base if key == "model.weights" else last).append(override)
    return tuple(base), tuple(last)


def configured_preset(
    name: str,
    *,
    seeds: Sequence[int] | None = None,
    jobs: int | None = None,
    cases: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
) -> StudyPreset:
    """The preset ``name`` with the command line's seeds, jobs, cases and extra overrides applied
    (the overrides after the preset's own, so that they win; keys the study varies are refused)."""
    try:
        preset = get_preset(name)
    except ValueError as error:
        raise InputError(str(error)) from None
    changes: dict[str, object] = {}
    if seeds is not None:
        changes["seeds"] = tuple(int(s) for s in seeds)
    if jobs is not None:
        changes["jobs"] = int(jobs)
    if cases is not None:
        changes["cases"] = tuple(cases)
    base, last = split_overrides(overrides)
    if base:
        changes["base_overrides"] = (*preset.base_overrides, *base)
    if last:
        changes["user_overrides"] = (*preset.user_overrides, *last)
    try:
        return preset.replace(**changes) if changes else preset
    except ValueError as error:
        raise InputError(str(error)) from None


def configured_mechanism_preset(
    name: str,
    *,
    seeds: Sequence[int] | None = None,
    jobs: int | None = None,
    arms: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
) -> MechanismPreset:
    """The mechanism preset ``name`` with the command line's seeds, jobs, arms and overrides (keys that
    the arms or the study set are refused)."""
    for override in overrides:
        key = override_key(override)
        owner = next((k for k in ARM_KEYS if key == k or key.startswith(k + ".")), None)
        if owner is not None:
            raise InputError(
                f"override {override!r}: the mechanism study's arms set {owner} themselves; "
                "choose arms with --arms, or run `pepso sweep`"
            )
    base, last = split_overrides(overrides)
    preset = get_mechanism_preset(name)
    changes: dict[str, object] = {}
    if seeds is not None:
        changes["seeds"] = tuple(int(s) for s in seeds)
    if jobs is not None:
        changes["jobs"] = int(jobs)
    if arms is not None:
        changes["arms"] = tuple(arms)
    if base or last:
        changes["base_overrides"] = (*preset.base_overrides, *base)
        changes["user_overrides"] = (*preset.user_overrides, *last)
    try:
        return preset.replace(**changes) if changes else preset
    except ValueError as error:
        raise InputError(str(error)) from None


def run_study(
    preset_name: str,
    out: str | Path,
    *,
    seeds: Sequence[int] | None = None,
    jobs: int | None = None,
    cases: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    cache_dir: str | Path | None = None,
    report_only: bool = False,
    command: str = "",
    publish: str | Path | None = None,
    log=print,
    arms: Sequence[str] | None = None,
) -> Path:
    """Runs (or resumes) the study of ``preset_name`` into ``out``; returns the report's path.

    ``overrides`` are Hydra overrides added to every run after the preset's (e.g.
    ``model.weights=IMAGENET1K_V1`` for the "user" initialisation; the hard-initialised runs still
    load the pretraining checkpoint, and the pretraining run itself starts from these weights).
    With ``report_only`` the wall time, run times, machine and command recorded by the invocation
    that made the runs (``summary.json``) are kept. ``publish`` also copies the report and its
    figures to that page (:func:`~pepso_lightning.study.report.publish_report`)."""

    from pepso_lightning.study.report import publish_report, recorded_invocation, write_report
    from pepso_lightning.study.runner import compose_run_config, plan_runs, run_all

    if preset_name in MECHANISM_PRESETS:
        if cases is not None:
            raise InputError(f"--cases: the {preset_name!r} preset has arms, not Table 1 cases (use --arms)")
        mechanism = configured_mechanism_preset(preset_name, seeds=seeds, jobs=jobs, arms=arms, overrides=overrides)
        from pepso_lightning.study.mechanism import run_mechanism_study

        report = run_mechanism_study(
            mechanism, out, cache_dir=cache_dir, report_only=report_only, command=command, log=log
        )
        if publish is not None:
            log(f"published: {publish_report(Path(out), publish, section='mechanism')}")
        return report
    if arms is not None:
        raise InputError(f"--arms: only the mechanism presets {sorted(MECHANISM_PRESETS)} have arms")
    preset = configured_preset(preset_name, seeds=seeds, jobs=jobs, cases=cases, overrides=overrides)
    study = Path(out)
    study.mkdir(parents=True, exist_ok=True)
    runs = plan_runs(preset, study, cache_dir=cache_dir)
    recorded = recorded_invocation(study, report_only)
    machine, command = recorded["machine"], recorded.get("command") or command
    start = time.perf_counter()
    log(f"study '{preset.name}': {len(runs)} runs into {study.resolve()} ({preset.jobs} worker process(es))")
    if report_only:
        times, wall_time = recorded.get("run_times_s") or {}, recorded.get("wall_time_s")
    else:
        times, wall_time = run_all(runs, study, jobs=preset.jobs, torch_threads=preset.torch_threads, log=log), None
    # The constant guess of the data the runs saw, as recorded by the invocation that made them.
    baseline = recorded.get("baseline")
    grid = next((s for s in runs if s.kind == "grid"), None)
    if baseline is None and grid is not None:
        from hydra.utils import instantiate

        from pepso_lightning.baseline import constant_guess

        baseline = constant_guess(instantiate(compose_run_config(grid.overrides).data))
    if not report_only:
        wall_time = time.perf_counter() - start
    report = write_report(
        preset, runs, study, baseline=baseline, command=command, wall_time_s=wall_time, run_times=times, machine=machine
    )
    log(f"report: {report}")
    if publish is not None:
        log(f"published: {publish_report(study, publish)}")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pepso study", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS) + sorted(MECHANISM_PRESETS),
        default="cpu",
        help="which study and size (default: cpu; 'mechanism': the PE-PSO mechanism study)",
    )
    parser.add_argument("--out", type=Path, required=True, help="study folder (runs/, figures/, report.md)")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds of the case grid (default: preset's)")
    parser.add_argument(
        "--cases",
        nargs="+",
        choices=sorted(CASE_LABELS),
        default=None,
        help="Table 1 cases (must include c1; default: preset's)",
    )
    parser.add_argument(
        "--arms",
        nargs="+",
        choices=sorted(ARMS),
        default=None,
        help="arms of a mechanism preset (must include conventional; default: preset's)",
    )
    parser.add_argument("--jobs", type=int, default=None, help="worker processes (default: preset's)")
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="where the synthetic sets are kept (default $PEPSO_CACHE or ~/.cache/pepso_lightning)",
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="Hydra overrides for every run, e.g. model.weights=IMAGENET1K_V1 (after `--`)",
    )
    parser.add_argument("--report-only", action="store_true", help="rebuild report.md from the run folders")
    parser.add_argument(
        "--publish",
        type=Path,
        default=None,
        metavar="PAGE",
        help="also copy the report to PAGE (e.g. docs/RESULTS.md), its figures beside it",
    )
    parser.add_argument(
        "--print-commands",
        action="store_true",
        help="print each run as a `python -m pepso_lightning.sweep` command and exit",
    )
    args = parser.parse_args(None if argv is None else list(argv))
    if args.jobs is not None and args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds must be distinct, got {args.seeds}")
    if args.arms is not None and "conventional" not in args.arms:
        parser.error(f"--arms must include conventional (the control), got {args.arms}")
    if args.cases is not None and "c1" not in args.cases:
        parser.error(f"--cases must include c1 (the conventional method, the control), got {args.cases}")
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {args.out}: is a file; expected a study folder (made if missing)")
    # The command that makes these runs (without the report-only, publishing and printing flags).
    given = list(argv if argv is not None else sys.argv[1:])
    kept = [
        a
        for i, a in enumerate(given)
        if a not in ("--report-only", "--publish", "--print-commands")
        and not (i > 0 and given[i - 1] == "--publish")
        and not a.startswith("--publish=")
    ]
    command = "pepso study " + " ".join(shlex.quote(a) for a in kept)
    from pepso_lightning.sweep import input_error

    try:
        if args.print_commands:
            from pepso_lightning.study.runner import compose_run_config, plan_runs, sweep_commands

            if args.preset in MECHANISM_PRESETS:
                from pepso_lightning.study.mechanism import plan_mechanism_runs

                mechanism = configured_mechanism_preset(
                    args.preset, seeds=args.seeds, arms=args.arms, overrides=args.overrides
                )
                runs = plan_mechanism_runs(mechanism, args.out, cache_dir=args.cache_dir)
            else:
                preset = configured_preset(args.preset, seeds=args.seeds, cases=args.cases, overrides=args.overrides)
                runs = plan_runs(preset, args.out, cache_dir=args.cache_dir)
            compose_run_config(runs[-1].overrides)  # an override Hydra refuses is named now, not by each job
            for line in sweep_commands(runs, args.out, report_command=command.strip() + " --report-only"):
                print(line)
            return 0
        run_study(
            args.preset,
            args.out,
            seeds=args.seeds,
            jobs=args.jobs,
            cases=args.cases,
            overrides=args.overrides,
            cache_dir=args.cache_dir,
            report_only=args.report_only,
            command=command.strip(),
            publish=args.publish,
            arms=args.arms,
        )
    except Exception as error:
        bad = input_error(error)  # a config, override or data folder the user got wrong: one line, exit 2
        if bad is None:
            raise
        raise bad from None
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
