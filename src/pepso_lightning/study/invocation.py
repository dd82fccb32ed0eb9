"""What a study folder records of the invocation that made its runs, and the two files it goes in.

Every report states the command, the machine, the wall time and run times of the invocation that
made the runs and the constant guess of their data; ``summary.json`` keeps them beside the summary,
so that a ``--report-only`` rebuild (:func:`recorded_invocation`) states the same, not its own.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pepso_lightning.files import write_json_atomic, write_text_atomic
from pepso_lightning.runs.layout import (
    PROVENANCE_FILE,
    RESULT_FILE,
    STUDY_REPORT_FILE,
    STUDY_SUMMARY_FILE,
    study_run_dir,
)

__all__ = [
    "Invocation",
    "code_description",
    "machine_description",
    "provenance_lines",
    "read_provenance",
    "recorded_invocation",
    "report_head",
    "run_provenance",
    "write_study_files",
]


@dataclass(frozen=True)
class Invocation:
    """The invocation that made a study's runs, as its report states it.

    ``wall_time_s`` None: not measured (a rebuild of a folder whose summary has none);
    ``run_times`` ``{run_id: seconds}`` of the runs it made; ``baseline`` the constant guess's test
    metrics on the runs' data (None: no run to compute it from); ``provenance`` every finished run's
    ``provenance.json`` (:func:`read_provenance`; a study may be made in parts, by several commits)."""

    command: str = ""
    machine: str = ""
    wall_time_s: float | None = None
    run_times: dict[str, float] = field(default_factory=dict)
    baseline: dict[str, float] | None = None
    provenance: dict[str, dict[str, Any] | None] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """Its entries of ``summary.json`` (what :func:`recorded_invocation` reads back)."""
        return {
            "baseline": self.baseline,
            "run_times_s": self.run_times,
            "wall_time_s": self.wall_time_s,
            "machine": self.machine,
            "command": self.command,
        }


def recorded_invocation(study_dir: str | os.PathLike[str], report_only: bool) -> dict[str, Any]:
    """What ``summary.json`` recorded of the invocation that made the runs (wall time, run times,
    command, machine, constant guess) when only the report is rebuilt, else nothing; ``"machine"`` is
    always set (recorded, or described now and said to be so)."""
    path = Path(study_dir) / STUDY_SUMMARY_FILE
    recorded: dict[str, Any] = json.loads(path.read_text()) if report_only and path.is_file() else {}
    recorded["machine"] = recorded.get("machine") or machine_description() + (
        " (described when this report was rebuilt, not during the runs)"
        if report_only
        else " (load average at the start of the runs)"
    )
    return recorded


def machine_description() -> str:
    """One line naming the machine: CPU model and cores, memory, load average, library versions."""
    import platform

    import lightning
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    memory = ""
    try:
        with open("/proc/meminfo") as f:
            kib = next(int(line.split()[1]) for line in f if line.startswith("MemTotal"))
        memory = f", {kib / 2**20:.0f} GiB memory"
    except (OSError, StopIteration, ValueError):
        pass
    load = ""
    if hasattr(os, "getloadavg"):
        load = ", load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
    return (
        f"{cpu}, {os.cpu_count()} logical cores{memory}{gpu}{load}; {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, torch {torch.__version__}, lightning {lightning.__version__}"
    )


def code_description() -> str:
    """The code that runs now: the package's version and, in a git checkout, its commit (and whether
    the package's sources differ from it), so that a study made in parts says which code made each part.

    >>> code_description().startswith("pepso-lightning ")
    True
    """
    import subprocess
    from importlib.metadata import PackageNotFoundError, version

    try:  # the installed distribution's version (the package root, which says the same, is the users' door)
        installed = version("pepso-lightning")
    except PackageNotFoundError:
        installed = "(not installed)"
    package = Path(__file__).resolve().parents[1]
    text = f"pepso-lightning {installed}"
    try:
        commit = subprocess.run(
            ["git", "-C", str(package), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if commit.returncode != 0:
            return text + " (not a git checkout)"
        changed = subprocess.run(
            ["git", "-C", str(package), "status", "--porcelain", "--", "."], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return text + " (git not available)"
    dirty = " with uncommitted changes to its sources" if changed.stdout.strip() else ""
    return f"{text} at git commit {commit.stdout.strip()}{dirty}"


def run_provenance(seconds: float, load_start: float | None, torch_threads: int) -> dict[str, Any]:
    """What a study run's ``provenance.json`` records: the code, the machine, the run's seconds and the
    1-minute load average when it started and when it ended (None where the platform has none)."""
    import datetime

    load_end = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "code": code_description(),
        "machine": machine_description(),
        "finished_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seconds": seconds,
        "load_average_start": load_start,
        "load_average_end": load_end,
        "torch_threads": torch_threads,
    }


def read_provenance(study_dir: str | os.PathLike[str], run_ids: Sequence[str]) -> dict[str, dict[str, Any] | None]:
    """``{run_id: its provenance.json}`` for the finished runs among ``run_ids`` (None: no record)."""
    records: dict[str, dict[str, Any] | None] = {}
    for run_id in run_ids:
        folder = study_run_dir(study_dir, run_id)
        if (folder / RESULT_FILE).is_file():
            path = folder / PROVENANCE_FILE
            records[run_id] = json.loads(path.read_text()) if path.is_file() else None
    return records


def provenance_lines(records: Mapping[str, Mapping[str, Any] | None]) -> list[str]:
    """One line per code version that made runs, naming how many and which, and one for the runs that
    have no record (made before the runner kept one, or ended before it was written).

    >>> records = {"a/seed0": {"code": "v1"}, "a/seed1": {"code": "v1"}, "a/seed3": {"code": "v1"}, "b/seed0": None}
    >>> provenance_lines(records)[2:4]
    ['- v1: 3 runs (a seeds 0-1, 3)', '- no provenance record: 1 run (b seed 0)']
    """
    groups: dict[str, list[str]] = {}
    for run_id, record in records.items():
        key = str(record["code"]) if record and "code" in record else "no provenance record"
        groups.setdefault(key, []).append(run_id)
    if not groups:
        return []
    lines = ["Code that made the runs:", ""]
    for code, ids in groups.items():
        lines.append(f"- {code}: {_counted_runs(ids)}")
    return [*lines, ""]


def machine_of(record: Mapping[str, Any]) -> str:
    """A provenance record's machine without its load average (which changes from run to run).

    >>> machine_of({"machine": "AMD EPYC, no GPU, load average 4.75 4.44 2.87; Linux 6.1, Python 3.11"})
    'AMD EPYC, no GPU; Linux 6.1, Python 3.11'
    """
    return re.sub(r", load average [0-9. ]+;", ";", str(record.get("machine", "unknown")))


def machine_lines(records: Mapping[str, Mapping[str, Any] | None], pair: tuple[str, str]) -> list[str]:
    """When the runs ran on more than one machine: each machine and its runs, and the seeds whose two
    arms of ``pair`` (treatment, control) ran on different machines. The same seed on the same commit
    gives the same run on one machine, not necessarily on another (its arithmetic may round otherwise,
    and training makes the difference grow), so in such a pair the arms differ in the machine too.

    >>> records = {f"{arm}/seed{s}": {"machine": m} for arm, s, m in
    ...            [("t", 0, "A"), ("c", 0, "A"), ("t", 1, "B"), ("c", 1, "A")]}
    >>> machines, pairs = machine_lines(records, ("t", "c"))[0].split(". Of ")
    >>> machines.split(": ", 1)[1]
    'A: 3 runs (t seed 0; c seeds 0-1); B: 1 run (t seed 1)'
    >>> pairs.split(":")[0]
    'the 2 pairs of t - c, 1 had its two arms made on different machines (seed 1)'
    """
    machines: dict[str, list[str]] = {}
    for run_id, record in records.items():
        if record:
            machines.setdefault(machine_of(record), []).append(run_id)
    if len(machines) < 2:
        return []
    where = {run_id: machine for machine, ids in machines.items() for run_id in ids}
    treatment, control = pair
    seeds = sorted(
        int(run_id.rpartition("/seed")[2])
        for run_id in where
        if run_id.startswith(f"{treatment}/seed") and f"{control}/{run_id.partition('/')[2]}" in where
    )
    split = [s for s in seeds if where[f"{treatment}/seed{s}"] != where[f"{control}/seed{s}"]]
    listed = "; ".join(f"{machine}: {_counted_runs(ids)}" for machine, ids in machines.items())
    named = f" ({'seed' if len(split) == 1 else 'seeds'} {', '.join(map(str, split))})" if split else ""
    return [
        f"The runs ran on {len(machines)} machines (as their provenance records describe them, the load aside): "
        f"{listed}. Of the {len(seeds)} pairs of {treatment} - {control}, {len(split)} had its two arms made on "
        f"different machines{named}: the same seed on the same commit gives the same run on one machine, not "
        "necessarily on another (its arithmetic may round otherwise, and training makes the difference grow), so "
        "those pairs differ in the machine too.",
        "",
    ]


def _counted_runs(run_ids: Sequence[str]) -> str:
    """``run_ids`` counted and named by seed ranges: "3 runs (a seeds 0-1, 3)", "1 run (b seed 0)"."""
    return f"{len(run_ids)} run{'s' if len(run_ids) != 1 else ''} ({_run_ranges(run_ids)})"


def _run_ranges(run_ids: Sequence[str]) -> str:
    """``arm/seedN`` ids as seed ranges per arm (171 ids fit one line); other ids as they are."""
    seeds: dict[str, list[int]] = {}
    others: list[str] = []
    for run_id in run_ids:
        prefix, _, last = run_id.rpartition("/seed")
        if prefix and last.isdigit():
            seeds.setdefault(prefix, []).append(int(last))
        else:
            others.append(run_id)
    parts = []
    for prefix, values in seeds.items():
        spans: list[str] = []
        for value in sorted(values):
            if spans and spans[-1].split("-")[-1] == str(value - 1):
                spans[-1] = f"{spans[-1].split('-')[0]}-{value}"
            else:
                spans.append(str(value))
        parts.append(f"{prefix} seed{'s' if len(values) > 1 else ''} {', '.join(spans)}")
    return "; ".join(parts + others)


def report_head(title: str, invocation: Invocation, facts: Sequence[str], wall_label: str) -> list[str]:
    """A report's first lines: the title, the command, ``facts`` (one paragraph), the machine and the
    wall time of ``wall_label`` (e.g. "the invocation that made the runs"), each where known.

    >>> report_head("T", Invocation(command="pepso study", wall_time_s=9.6, run_times={"a": 4.0}), ["F."], "it")
    ['# T', '', 'Command: `pepso study`', '', 'F.', '', 'Wall time of it: 10 s (1 runs made, 4 run-seconds).', '']
    """
    lines = [f"# {title}", ""]
    if invocation.command:
        lines += [f"Command: `{invocation.command}`", ""]
    lines += [*facts, ""]
    if invocation.machine:
        lines += [f"Machine: {invocation.machine}.", ""]
    if invocation.wall_time_s is not None:
        times = invocation.run_times
        made = f" ({len(times)} runs made, {sum(times.values()):.0f} run-seconds)" if times else ""
        lines += [f"Wall time of {wall_label}: {invocation.wall_time_s:.0f} s{made}.", ""]
    lines += _parts_line(invocation)
    return lines + provenance_lines(invocation.provenance)


def _parts_line(invocation: Invocation) -> list[str]:
    """A study made in parts: how many of the finished runs the invocation stated above made.

    >>> _parts_line(Invocation(run_times={"a/seed0": 1.0}, provenance={"a/seed0": None, "a/seed1": None}))[0][:61]
    'The invocation stated above made 1 of the 2 finished runs; ot'
    """
    finished, made = set(invocation.provenance), set(invocation.run_times)
    if not invocation.run_times or finished <= made:
        return []
    return [
        f"The invocation stated above made {len(finished & made)} of the {len(finished)} finished runs; other "
        "invocations made the rest (the study was made in parts).",
        "",
    ]


def write_study_files(study_dir: str | os.PathLike[str], summary: Mapping[str, Any], lines: Sequence[str]) -> Path:
    """Writes ``summary.json`` (``summary``) and ``report.md`` (``lines``) into ``study_dir``, each
    atomically; returns the report's path."""
    study = Path(study_dir)
    write_json_atomic(study / STUDY_SUMMARY_FILE, summary)
    return write_text_atomic(study / STUDY_REPORT_FILE, "\n".join(lines))
