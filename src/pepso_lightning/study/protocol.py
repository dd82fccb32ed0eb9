"""A study as the user asks for it: a preset with the user's seeds, jobs, cases or arms and Hydra
overrides (keys the study varies itself are refused, naming the option that sets them), run or
resumed into a folder, or listed as one command per run (``pepso study`` is the command)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

from pepso_lightning.errors import InputError
from pepso_lightning.study.mechanism import ARM_KEYS, MECHANISM_PRESETS, MechanismPreset, get_mechanism_preset
from pepso_lightning.study.presets import StudyPreset, get_preset

__all__ = ["configured_mechanism_preset", "configured_preset", "run_study", "split_overrides", "study_commands"]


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

        from pepso_lightning.runs.baseline import constant_guess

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


def study_commands(
    preset_name: str,
    out: str | Path,
    *,
    seeds: Sequence[int] | None = None,
    cases: Sequence[str] | None = None,
    arms: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    cache_dir: str | Path | None = None,
    report_command: str = "",
) -> list[str]:
    """Each run of the study as a ``pepso sweep`` command, in launch order (``--print-commands``)."""
    from pepso_lightning.study.runner import compose_run_config, plan_runs, sweep_commands

    if preset_name in MECHANISM_PRESETS:
        from pepso_lightning.study.mechanism import plan_mechanism_runs

        mechanism = configured_mechanism_preset(preset_name, seeds=seeds, arms=arms, overrides=overrides)
        runs = plan_mechanism_runs(mechanism, out, cache_dir=cache_dir)
    else:
        preset = configured_preset(preset_name, seeds=seeds, cases=cases, overrides=overrides)
        runs = plan_runs(preset, out, cache_dir=cache_dir)
    compose_run_config(runs[-1].overrides)  # an override Hydra refuses is named now, not by each job
    return sweep_commands(runs, out, report_command=report_command)
