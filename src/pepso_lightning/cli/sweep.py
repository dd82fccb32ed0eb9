"""``pepso sweep [overrides]``: Hydra runs and sweeps over the package's configs.

pepso sweep                                           # one run, the CPU defaults
pepso sweep pso=off                                   # the conventional method
pepso sweep -m pso.omega=0.5,0.3,0.2,0.1 pso.omega_damp=0.5
pepso sweep experiment=table1                         # the paper's five Table 1 cases
pepso sweep -m experiment=table1 hydra/launcher=joblib hydra.launcher.n_jobs=2
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

import hydra
from omegaconf import DictConfig

from pepso_lightning.errors import InputError
from pepso_lightning.runs.hydra import CONFIG_MODULE, input_error, register_schemas, run


class _JobInputError(BaseException):
    """Carries a run's input error out of Hydra (which reports and re-wraps every ``Exception``)."""


@hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name="config")
def _hydra_main(cfg: DictConfig) -> float:
    try:
        return run(cfg)
    except Exception as error:
        bad = input_error(error)
        if bad is None:
            raise
        raise _JobInputError(str(bad)) from None


def main(argv: Sequence[str] | None = None, prog: str = "pepso sweep") -> int:
    """``pepso sweep [hydra overrides]``. A config, override or data folder the user got wrong raises
    :class:`~pepso_lightning.errors.InputError` or an error of Hydra's that the dispatcher
    (:mod:`pepso_lightning.cli`) prints as one line, exit status 2."""
    register_schemas()
    saved_argv, saved_env = sys.argv, os.environ.get("HYDRA_FULL_ERROR")
    if argv is not None:
        sys.argv = [prog, *argv]
    # Hydra prints an error and exits 1 itself unless HYDRA_FULL_ERROR is set; set, the exception
    # comes here, where input errors become one line and anything else stays a traceback.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        _hydra_main()
    except _JobInputError as error:
        raise InputError(str(error)) from None
    finally:
        sys.argv = saved_argv
        if saved_env is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved_env
    return 0
