"""A study as the user asks for it: a preset with the user's seeds, jobs, cases or arms and Hydra
overrides (keys the study varies itself are refused, naming the option that sets them), run or
resumed into a folder, or listed as one command per run (``pepso study`` is the command)."""

from __future__ import annotations

import shlex
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pepso_lightning.errors import InputError, invalid_argument
from pepso_lightning.study.mechanism import (
    ALL_ARMS,
    ARM_KEYS,
    MECHANISM_PRESETS,
    MechanismPreset,
    get_mechanism_preset,
    plan_mechanism_runs,
    write_mechanism_report,
)
from pepso_lightning.study.presets import StudyPreset, get_preset
from pepso_lightning.study.report import publish_report, write_report
from pepso_lightning.study.runner import RunSpec, compose_run_config, make_runs, plan_runs, sweep_commands

__all__ = [
    "StudyRequest",
    "configured_preset",
    "making_command",
    "refuse_arm_keys",
    "run_or_list",
    "run_request",
    "run_study",
    "split_overrides",
    "study_commands",
]


#: Override keys the study sets itself, per run, by what sets them: a user value would silently
#: make the runs equal.
STUDY_KEYS = {
    "--seeds": ("seed", "data.seed"),
    "--cases": ("case", "pso"),
    "the K-fold plan": (
        "data.fold",
        "data.num_folds",
        "data.split",
        "data.split_fractions",
        "run_test",
        "monitor",
    ),
    "the easy/hard plan": ("data.synthetic_variant",),
    "the preset": ("data.synthetic_n",),
    "the hard pretraining": ("save_weights",),
}

#: The flags of a ``pepso study`` command line that only rebuild, publish or print: the command
#: recorded in the report leaves them out.
_NOT_MAKING_RUNS = ("--report-only", "--print-commands", "--wait")
#: Options that say where the runs go or what to do with the report, not which runs: with one value, and
#: with a list of values (until the next option).
_WHERE_ONE, _WHERE_MANY = ("--publish", "--launcher"), ("--slurm",)


def override_key(override: str) -> str:
    """``trainer.max_epochs`` of ``trainer.max_epochs=1`` (also ``+key=``, ``++key=``, ``~key``)."""
    return override.split("=", 1)[0].lstrip("+~").strip()


def _covered(key: str, prefixes: Sequence[str]) -> str | None:
    """The first of ``prefixes`` that ``key`` is or lies under (``pso`` covers ``pso.omega``), or None."""
    return next((p for p in prefixes if key == p or key.startswith(p + ".")), None)


def split_overrides(overrides: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(those for every run's base, those applied last); refuses keys the study varies itself."""
    base: list[str] = []
    last: list[str] = []
    for override in overrides:
        if "=" not in override:
            raise invalid_argument("override", "KEY=VALUE (e.g. trainer.max_epochs=1)", override, InputError)
        key = override_key(override)
        owner = next((o for o, keys in STUDY_KEYS.items() if _covered(key, keys)), None)
        if owner is not None or key.startswith("hydra."):
            raise InputError(
                f"override {override!r}: the study sets {key} itself for each run "
                f"({owner or 'hydra: one folder per run'}); change it there, or run `pepso sweep`"
            )
        (base if key == "model.weights" else last).append(override)
    return tuple(base), tuple(last)


def _named(get: Callable[[str], Any], name: str) -> Any:
    try:
        return get(name)
    except ValueError as error:
        raise InputError(str(error)) from None


def _configured(
    preset: Any,
    *,
    seeds: Sequence[int] | None,
    jobs: int | None,
    overrides: Sequence[str],
    score: str | None = None,
    **choices: Any,
) -> Any:
    """``preset`` (of either kind) with the command line's seeds, jobs, ``choices`` (cases or arms,
    None: the preset's), scoring rule (None: the preset's) and extra overrides (after the preset's
    own, so that they win)."""
    changes: dict[str, object] = {name: tuple(value) for name, value in choices.items() if value is not None}
    if score is not None:
        changes["score"] = score
    if seeds is not None:
        changes["seeds"] = tuple(int(s) for s in seeds)
    if jobs is not None:
        changes["jobs"] = int(jobs)
    base, last = split_overrides(overrides)
    if base:
        changes["base_overrides"] = (*preset.base_overrides, *base)
    if last:
        changes["user_overrides"] = (*preset.user_overrides, *last)
    try:
        return preset.replace(**changes) if changes else preset
    except ValueError as error:
        raise InputError(str(error)) from None


def configured_preset(
    name: str,
    *,
    seeds: Sequence[int] | None = None,
    jobs: int | None = None,
    cases: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    score: str | None = None,
) -> StudyPreset:
    """The preset ``name`` with the command line's seeds, jobs, cases, scoring rule and extra
    overrides applied (the overrides after the preset's own, so that they win; keys the study varies
    are refused)."""
    preset = _named(get_preset, name)
    return _configured(preset, seeds=seeds, jobs=jobs, cases=cases, overrides=overrides, score=score)


def refuse_arm_keys(overrides: Sequence[str]) -> None:
    """Refuses overrides of what the mechanism study's arms set: a user value would make arms equal."""
    for override in overrides:
        owner = _covered(override_key(override), ARM_KEYS)
        if owner is not None:
            raise InputError(
                f"override {override!r}: the mechanism study's arms set {owner} themselves; "
                "choose arms with --arms, or run `pepso sweep`"
            )


@dataclass(frozen=True)
class StudyRequest:
    """What ``pepso study`` is asked for: a preset of either kind by name, the study folder, and the
    command line's changes (None: the preset's; ``cases`` only for the Table 1 presets, ``arms``
    only for the mechanism ones)."""

    preset_name: str
    out: Path
    seeds: Sequence[int] | None = None
    jobs: int | None = None
    cases: Sequence[str] | None = None
    arms: Sequence[str] | None = None
    overrides: Sequence[str] = ()
    cache_dir: str | Path | None = None
    #: A scoring rule reported beside the ESA score (:mod:`pepso_lightning.study.scoring`); None: none.
    score: str | None = None
    #: Where the runs go: "pool" (worker processes of this machine), "submitit_local" or "submitit_slurm"
    #: (:mod:`.cluster`), with submitit's SLURM parameters; ``wait``: wait for the jobs and write the report.
    launcher: str = "pool"
    slurm: Mapping[str, Any] = field(default_factory=dict)
    wait: bool = True

    @property
    def mechanism(self) -> bool:
        return self.preset_name in MECHANISM_PRESETS

    @property
    def published_section(self) -> str:
        """The section of a ``--publish`` page this study's report replaces: ``"table1"`` for every
        Table 1 preset, ``"mechanism"`` for the mechanism study's, else the preset's own name (the
        eq6 study, a mechanism preset too, must not replace the mechanism study's section).

        >>> [StudyRequest(name, Path("s")).published_section for name in ("cpu", "mechanism-tiny", "eq6")]
        ['table1', 'mechanism', 'eq6']
        """
        if not self.mechanism:
            return "table1"
        return "mechanism" if self.preset_name in ("mechanism", "mechanism-tiny") else self.preset_name

    def preset(self) -> StudyPreset | MechanismPreset:
        """The named preset with the changes applied (InputError: a change it does not take)."""
        if self.mechanism:
            if self.cases is not None:
                raise InputError(f"--cases: the {self.preset_name!r} preset has arms, not Table 1 cases (use --arms)")
            refuse_arm_keys(self.overrides)
            preset = _named(get_mechanism_preset, self.preset_name)
            # In the study's own order, so that an arm that replays another's slack runs after it.
            arms = None if self.arms is None else [a for a in ALL_ARMS if a in self.arms]
            return _configured(
                preset, seeds=self.seeds, jobs=self.jobs, arms=arms, overrides=self.overrides, score=self.score
            )
        if self.arms is not None:
            raise InputError(f"--arms: only the mechanism presets {sorted(MECHANISM_PRESETS)} have arms")
        return configured_preset(
            self.preset_name,
            seeds=self.seeds,
            jobs=self.jobs,
            cases=self.cases,
            overrides=self.overrides,
            score=self.score,
        )

    def plan(self, preset: StudyPreset | MechanismPreset) -> list[RunSpec]:
        """Every run of ``preset`` (:meth:`preset`) in launch order."""
        if isinstance(preset, MechanismPreset):
            return plan_mechanism_runs(preset, self.out, cache_dir=self.cache_dir)
        return plan_runs(preset, self.out, cache_dir=self.cache_dir)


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
    log: Callable[[str], None] = print,
    arms: Sequence[str] | None = None,
) -> Path:
    """Runs (or resumes) the study of ``preset_name`` into ``out``; returns the report's path.

    ``overrides`` are Hydra overrides added to every run after the preset's (e.g.
    ``model.weights=IMAGENET1K_V1`` for the "user" initialisation; the hard-initialised runs still
    load the pretraining checkpoint, and the pretraining run itself starts from these weights).
    With ``report_only`` the wall time, run times, machine and command recorded by the invocation
    that made the runs (``summary.json``) are kept. ``publish`` also copies the report and its
    figures to that page (:func:`~pepso_lightning.study.report.publish_report`)."""
    request = StudyRequest(
        preset_name, Path(out), seeds=seeds, jobs=jobs, cases=cases, arms=arms, overrides=overrides, cache_dir=cache_dir
    )
    report = run_request(request, report_only=report_only, command=command, publish=publish, log=log)
    assert report is not None  # the pool waits for its runs
    return report


def run_request(
    request: StudyRequest,
    *,
    report_only: bool = False,
    command: str = "",
    publish: str | Path | None = None,
    log: Callable[[str], None] = print,
) -> Path | None:
    """:func:`run_study` of a :class:`StudyRequest`; None when the runs were submitted without waiting
    (the report is then made with ``--report-only`` once they have ended)."""
    preset = request.preset()
    study = request.out
    study.mkdir(parents=True, exist_ok=True)
    runs = request.plan(preset)
    where = f"{preset.jobs} worker process(es)" if request.launcher == "pool" else request.launcher
    log(f"study '{preset.name}': {len(runs)} runs into {study.resolve()} ({where})")
    runner = None if request.launcher == "pool" else _cluster_runner(request)
    if runner is not None and not request.wait and not report_only:
        runner(runs, study, jobs=preset.jobs, torch_threads=preset.torch_threads, log=log)
        log(f"the report, once the jobs have ended: {command or 'pepso study ...'} --report-only")
        return None
    invocation = make_runs(
        runs,
        study,
        jobs=preset.jobs,
        torch_threads=preset.torch_threads,
        report_only=report_only,
        command=command,
        log=log,
        runner=runner,
    )
    if isinstance(preset, MechanismPreset):
        report = write_mechanism_report(preset, runs, study, invocation)
    else:
        report = write_report(preset, runs, study, invocation)
    log(f"report: {report}")
    if publish is not None:
        # One page holds a section per study; publishing replaces only this one's.
        log(f"published: {publish_report(study, publish, section=request.published_section)}")
    return report


def _cluster_runner(request: StudyRequest) -> Callable[..., dict[str, float]]:
    """:func:`~pepso_lightning.study.cluster.submit_runs` with the request's launcher and options (the
    ``jobs`` a pool would use do not apply: the cluster schedules the jobs)."""
    from pepso_lightning.study.cluster import submit_runs

    def runner(runs: Sequence[RunSpec], study_dir: Any, *, jobs: int, torch_threads: int, log: Any) -> dict[str, float]:
        return submit_runs(
            runs,
            study_dir,
            launcher=request.launcher,
            options=request.slurm,
            jobs=jobs,
            torch_threads=torch_threads,
            wait=request.wait,
            log=log,
        )

    return runner


def study_commands(request: StudyRequest, report_command: str = "") -> list[str]:
    """Each run of the study as a ``pepso sweep`` command, in launch order (``--print-commands``)."""
    runs = request.plan(request.preset())
    compose_run_config(runs[-1].overrides)  # an override Hydra refuses is named now, not by each job
    return sweep_commands(runs, request.out, report_command=report_command)


def making_command(argv: Sequence[str]) -> str:
    """The ``pepso study`` command of the arguments ``argv`` that makes the runs: without the flags
    that only rebuild, publish or print (and ``--publish``'s page).

    >>> making_command(["--preset", "tiny", "--out", "my study", "--publish", "docs/R.md", "--report-only"])
    "pepso study --preset tiny --out 'my study'"
    >>> making_command(["--preset", "tiny", "--launcher", "submitit_slurm", "--slurm", "partition=gpu", "time=60",
    ...                 "--wait", "--out", "s"])
    'pepso study --preset tiny --out s'
    """
    kept: list[str] = []
    skip_one = skip_many = False
    for a in argv:
        if skip_one or (skip_many and not a.startswith("-")):
            skip_one = False
            continue
        skip_many = False
        name = a.split("=", 1)[0]
        if a in _NOT_MAKING_RUNS or (name in (*_WHERE_ONE, *_WHERE_MANY) and "=" in a):
            continue
        if a in _WHERE_ONE or a in _WHERE_MANY:
            skip_one, skip_many = a in _WHERE_ONE, a in _WHERE_MANY
            continue
        kept.append(a)
    return ("pepso study " + " ".join(shlex.quote(a) for a in kept)).strip()


def run_or_list(
    request: StudyRequest,
    *,
    argv: Sequence[str],
    list_commands: bool = False,
    report_only: bool = False,
    publish: str | Path | None = None,
    log: Callable[[str], None] = print,
) -> None:
    """``pepso study``'s work once its arguments are parsed (``argv``: as given): each run as a command
    (``list_commands``), else the study run, resumed or, with ``report_only``, its report rebuilt."""
    command = making_command(argv)
    if list_commands:
        for line in study_commands(request, report_command=command + " --report-only"):
            log(line)
    else:
        run_request(request, report_only=report_only, command=command, publish=publish, log=log)
