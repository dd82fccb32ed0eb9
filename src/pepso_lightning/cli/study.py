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
from collections.abc import Sequence
from pathlib import Path

from pepso_lightning.errors import InputError
from pepso_lightning.study.mechanism import ARMS, MECHANISM_PRESETS
from pepso_lightning.study.presets import CASE_LABELS, PRESETS
from pepso_lightning.study.protocol import run_study, study_commands

__all__ = ["main"]


def main(argv: Sequence[str] | None = None, prog: str = "pepso study") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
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
        help="print each run as a `python -m pepso_lightning.cli sweep` command and exit",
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
    if args.print_commands:
        for line in study_commands(
            args.preset,
            args.out,
            seeds=args.seeds,
            cases=args.cases,
            arms=args.arms,
            overrides=args.overrides,
            cache_dir=args.cache_dir,
            report_command=command.strip() + " --report-only",
        ):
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
    return 0
