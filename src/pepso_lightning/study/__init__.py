"""The paper's experiments as one study: Table 1 cases over seeds, two initialisations, K-fold,
paired statistics, figures and a Markdown report (``pepso study``)."""

from pepso_lightning.study.presets import CASE_LABELS, PRESETS, StudyPreset, get_preset
from pepso_lightning.study.protocol import run_study
from pepso_lightning.study.runner import BatchLossRecorder, RunSpec, execute_run, plan_runs, run_all
from pepso_lightning.study.stats import PairedSummary, paired_summary, sign_flip_test, t_cdf, t_quantile

__all__ = [
    "run_study",
    "CASE_LABELS",
    "PRESETS",
    "StudyPreset",
    "get_preset",
    "BatchLossRecorder",
    "RunSpec",
    "execute_run",
    "plan_runs",
    "run_all",
    "PairedSummary",
    "paired_summary",
    "sign_flip_test",
    "t_cdf",
    "t_quantile",
]
