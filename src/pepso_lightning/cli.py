"""The ``pepso`` console script: one entry point, one sub-command per job.

Sub-commands are imported lazily so that ``pepso synth`` does not pay for importing Lightning.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Sequence

# sub-command -> (module, function, one-line help). Each function takes argv and returns an exit code.
_COMMANDS: dict[str, tuple[str, str, str]] = {
    "fit": ("pepso_lightning.lightning_cli", "main", "train (LightningCLI: pepso fit -c soyuz_cpu)"),
    "validate": ("pepso_lightning.lightning_cli", "main", "validate a model (LightningCLI)"),
    "test": ("pepso_lightning.lightning_cli", "main", "test a model (LightningCLI)"),
    "predict": ("pepso_lightning.lightning_cli", "main", "predict poses (LightningCLI)"),
    "demo": ("pepso_lightning.demo", "main", "PE-PSO vs the conventional method on synthetic data, in minutes"),
    "sweep": ("pepso_lightning.sweep", "main", "Hydra runs and sweeps (pepso sweep -m pso.omega=0.5,0.3)"),
    "study": ("pepso_lightning.study.cli", "main", "the paper's protocol: Table 1 cases over seeds, K-fold, report"),
    "synth": ("pepso_lightning.data.synth_cli", "main", "render a synthetic Soyuz dataset in URSO layout"),
    "export": ("pepso_lightning.export", "main", "export a trained checkpoint's pose network to ONNX"),
    "config": ("pepso_lightning.cli", "config_main", "print a LightningCLI config shipped in the package"),
}
# LightningCLI sub-commands receive their own name as the first argument.
_PASS_NAME = {"fit", "validate", "test", "predict"}
# Commands whose messages carry the name they were called by.
_TAKES_PROG = {"config", "export"}


def _usage(prog: str = "pepso") -> str:
    lines = [f"usage: {prog} <command> [options]", "", "commands:"]
    width = max(len(name) for name in _COMMANDS)
    lines += [f"  {name:<{width}}  {help_}" for name, (_, _, help_) in _COMMANDS.items()]
    lines.append(f"\n'{prog} <command> --help' describes a command's options.")
    return "\n".join(lines)


def _bad_input_types() -> tuple[type[BaseException], ...]:
    from pepso_lightning.data.formats import DatasetFormatError
    from pepso_lightning.errors import InputError

    return DatasetFormatError, InputError


def main(argv: Sequence[str] | None = None, prog: str = "pepso") -> int:
    """Runs ``<prog> <command> [options]``; ``argv`` None = the command line. Bad input (a dataset
    that fails its checks, a missing file, a refused argument) is one line on stderr and exit status 2."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage(prog))
        return 0
    name, rest = args[0], args[1:]
    if name not in _COMMANDS:
        print(f"{prog}: unknown command {name!r}; expected one of {sorted(_COMMANDS)}\n", file=sys.stderr)
        print(_usage(prog), file=sys.stderr)
        return 2
    module, function, _ = _COMMANDS[name]
    # Lightning 2.6 calls a torch 2.14 API that warns on every run; nothing a user can act on.
    warnings.filterwarnings(
        "ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated", category=FutureWarning
    )
    command = importlib.import_module(module)
    try:
        if name in _PASS_NAME:  # LightningCLI sub-commands receive their own name first
            code = command.main([name, *rest], prog=prog)
        elif name in _TAKES_PROG:
            code = getattr(command, function)(rest, prog=f"{prog} {name}")
        else:
            code = getattr(command, function)(rest)
        return int(code or 0)
    except _bad_input_types() as error:  # bad input, not a bug: the message says which file and what
        print(f"{prog} {name}: error: {error}", file=sys.stderr)
        return 2
    except Exception as error:
        from pepso_lightning.errors import download_failure

        failure = download_failure(error)  # e.g. --model.weights IMAGENET1K_V2 without network
        if failure is None:
            raise
        print(f"{prog} {name}: error: {failure}", file=sys.stderr)
        return 2


def config_main(argv: Sequence[str], prog: str = "pepso config") -> int:
    """``pepso config NAME``: prints the packaged LightningCLI config NAME (to redirect into a file)."""
    import argparse

    from pepso_lightning.configs import names, packaged_config_path

    parser = argparse.ArgumentParser(
        prog=prog,
        description="Prints a LightningCLI config shipped in the "
        "package, e.g. `pepso config soyuz_cpu > my.yaml`, then `pepso fit -c my.yaml`. "
        "`-c NAME` takes one directly.",
    )
    parser.add_argument("name", choices=names(), help="which config")
    args = parser.parse_args(list(argv))
    path = packaged_config_path(args.name)
    assert path is not None
    sys.stdout.write(path.read_text())
    return 0


def lightning_main(argv: Sequence[str] | None = None) -> int:
    """The ``lightning`` console script (``lightning fit -c conf/soyuz.yaml``)."""
    return main(argv, prog="lightning")


if __name__ == "__main__":
    raise SystemExit(main())
