"""What a study folder records of the invocation that made its runs, and the two files it goes in.

Every report states the command, the machine, the wall time and run times of the invocation that
made the runs and the constant guess of their data; ``summary.json`` keeps them beside the summary,
so that a ``--report-only`` rebuild (:func:`recorded_invocation`) states the same, not its own.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pepso_lightning.files import write_json_atomic, write_text_atomic
from pepso_lightning.runs.layout import STUDY_REPORT_FILE, STUDY_SUMMARY_FILE

__all__ = ["Invocation", "machine_description", "recorded_invocation", "report_head", "write_study_files"]


@dataclass(frozen=True)
class Invocation:
    """The invocation that made a study's runs, as its report states it.

    ``wall_time_s`` None: not measured (a rebuild of a folder whose summary has none);
    ``run_times`` ``{run_id: seconds}`` of the runs it made; ``baseline`` the constant guess's test
    metrics on the runs' data (None: no run to compute it from)."""

    command: str = ""
    machine: str = ""
    wall_time_s: float | None = None
    run_times: dict[str, float] = field(default_factory=dict)
    baseline: dict[str, float] | None = None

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
    return lines


def write_study_files(study_dir: str | os.PathLike[str], summary: Mapping[str, Any], lines: Sequence[str]) -> Path:
    """Writes ``summary.json`` (``summary``) and ``report.md`` (``lines``) into ``study_dir``, each
    atomically; returns the report's path."""
    study = Path(study_dir)
    write_json_atomic(study / STUDY_SUMMARY_FILE, summary)
    return write_text_atomic(study / STUDY_REPORT_FILE, "\n".join(lines))
