"""The ``pepso`` console script: one entry point, one sub-command per job.

Sub-commands are imported lazily so that ``pepso synth`` does not pay for importing Lightning.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

# sub-command -> (module, function, one-line help). Each function takes argv and returns an exit code.
_COMMANDS: dict[str, tuple[str, str, str]] = {
    "fit": ("pepso_lightning.lightning_cli", "main", "train (LightningCLI: pepso fit -c conf/soyuz.yaml)"),
    "validate": ("pepso_lightning.lightning_cli", "main", "validate a model (LightningCLI)"),
    "test": ("pepso_lightning.lightning_cli", "main", "test a model (LightningCLI)"),
    "predict": ("pepso_lightning.lightning_cli", "main", "predict poses (LightningCLI)"),
    "demo": ("pepso_lightning.demo", "main", "PE-PSO vs the conventional method on synthetic data, in minutes"),
    "sweep": ("pepso_lightning.sweep", "main", "Hydra runs and sweeps (pepso sweep -m pso.omega=0.5,0.3)"),
    "study": ("pepso_lightning.study.cli", "main", "the paper's protocol: Table 1 cases over seeds, K-fold, report"),
    "synth": ("pepso_lightning.data.synth_cli", "main", "render a synthetic Soyuz dataset in URSO layout"),
}
# LightningCLI sub-commands receive their own name as the first argument.
_PASS_NAME = {"fit", "validate", "test", "predict"}


def _usage() -> str:
    lines = ["usage: pepso <command> [options]", "", "commands:"]
    width = max(len(name) for name in _COMMANDS)
    lines += [f"  {name:<{width}}  {help_}" for name, (_, _, help_) in _COMMANDS.items()]
    lines.append("\n'pepso <command> --help' describes a command's options.")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in _COMMANDS:
        print(f"pepso: unknown command {name!r}; expected one of {sorted(_COMMANDS)}\n", file=sys.stderr)
        print(_usage(), file=sys.stderr)
        return 2
    module, function, _ = _COMMANDS[name]
    forwarded = [name, *rest] if name in _PASS_NAME else rest
    from pepso_lightning.data.formats import DatasetFormatError

    try:
        return int(getattr(importlib.import_module(module), function)(forwarded) or 0)
    except DatasetFormatError as error:  # bad input, not a bug: the message says which file and what
        print(f"pepso {name}: error: {error}", file=sys.stderr)
        return 2


def lightning_main(argv: Sequence[str] | None = None) -> int:
    """The ``lightning`` console script (``lightning fit -c conf/soyuz.yaml``)."""
    return main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
