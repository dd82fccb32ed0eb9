"""``pepso study --preset mechanism``: does the swarm's choice of slack help, and does binding
particles to batches matter?

The Table 1 study compares PE-PSO with the conventional method as the paper wires it. This study
isolates the mechanism with arms that differ in one thing each, all on the demo's model and data,
paired by seed (the same initial weights, the same fixed batches in the same order):

- ``conventional``: no slack; the control of every "does it change anything" comparison.
- ``pso_pixel``: PE-PSO (w = 0.3, w_damp = 0.5, Eq. 5 fitness), slack read as a brightness
  offset per image (``slack_mode="pixel_offset"``), particle k bound to fixed batch k.
- ``random_pixel``: the same slack reading with values drawn uniformly in [-20, 20] at every step
  (``RandomSlackCallback``): "the swarm's choice" against "any slack, acting as noise".
- ``pso_pixel_unbound``: as ``pso_pixel`` (the same batches in the same order), but the particle
  is the batch's position in the epoch, as with a reshuffling loader: only the binding differs.
- ``pso_pixel_reshuffled``: as ``pso_pixel`` on a loader that reshuffles the samples every epoch
  (the paper's wiring; the Table 1 study's) and its control ``conventional_reshuffled``.
- ``pso_input`` and ``pso_loss_weight``: the two other readings of Eq. 6 (slack as a head input,
  slack as a per-sample loss weight), bound to fixed batches.

Runs go seed by seed (every arm of seed 0, then of seed 1, ...), so a study stopped early still
holds complete pairs; it resumes like the Table 1 study.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pepso_lightning.runs.figures import figure, legend
from pepso_lightning.runs.layout import FIGURES_DIR, pso_history_path, study_run_dir
from pepso_lightning.study.invocation import Invocation, machine_lines, report_head, write_study_files
from pepso_lightning.study.presets import _demo_overrides, _tiny, check_seeds_and_counts
from pepso_lightning.study.report import (
    PAPER_CHANGES,
    _fmt,
    _mean_sd,
    _num,
    figure_lines,
    load_results,
    metric_by_metric,
    prediction_reading,
)
from pepso_lightning.study.runner import RunSpec, _budget, _quote, base_overrides, seed_overrides
from pepso_lightning.study.scoring import check_study_score, score_keys
from pepso_lightning.study.stats import (
    SIGN_FLIP_EXACT_MAX_N,
    bounds,
    holm,
    minimum_detectable_effect,
    paired_summary,
    paired_t_p_value,
    pairs_needed,
    sd_upper_bound,
    sign_flip_method,
)

__all__ = [
    "Arm",
    "ARMS",
    "COMPARISONS",
    "MechanismPreset",
    "MECHANISM_PRESETS",
    "get_mechanism_preset",
    "plan_mechanism_runs",
    "summarise_mechanism",
    "write_mechanism_report",
    "MECHANISM_KEYS",
]

_EQ5 = "pso.fitness_keys=[loss,loss_position,loss_orientation]"
_W = ("pso.omega=0.3", "pso.omega_damp=0.5")
_FIXED = "data.train_batches=fixed"


@dataclass(frozen=True)
class Arm:
    """One arm of the study: a name (its run folder), a label and the Hydra overrides that make it.
    ``replays``: the arm whose run of the same seed this one replays the slack of (its
    ``pso_history.pt``), so it runs after that run."""

    name: str
    label: str
    overrides: tuple[str, ...]
    replays: str | None = None


ARMS: dict[str, Arm] = {
    a.name: a
    for a in (
        # The controls have their treatment's network and no slack: a pixel-offset (or loss-weight)
        # URSONet without slack sees the images unchanged, a head-input one gets the neutral 0.
        Arm("conventional", "conventional, fixed batches", ("model.slack_mode=pixel_offset", "pso=off", _FIXED)),
        Arm("conventional_input", "conventional, head-input network", ("model.slack_mode=input", "pso=off", _FIXED)),
        Arm("pso_pixel", "PE-PSO, pixel offset, bound", ("model.slack_mode=pixel_offset", _FIXED, _EQ5, *_W)),
        Arm(
            "shuffled_pixel",
            "the swarm's slack shuffled, pixel offset",
            ("pso=shuffled", "model.slack_mode=pixel_offset", _FIXED),
            replays="pso_pixel",
        ),
        Arm("random_pixel", "random slack, pixel offset", ("pso=random", "model.slack_mode=pixel_offset", _FIXED)),
        Arm(
            "pso_pixel_unbound",
            "PE-PSO, pixel offset, unbound",
            ("model.slack_mode=pixel_offset", _FIXED, _EQ5, *_W, "pso.particle_key=null"),
        ),
        Arm("pso_input", "PE-PSO, head input, bound", ("model.slack_mode=input", _FIXED, _EQ5, *_W)),
        Arm(
            "shuffled_input",
            "the swarm's slack shuffled, head input",
            ("pso=shuffled", "model.slack_mode=input", _FIXED),
            replays="pso_input",
        ),
        Arm("pso_loss_weight", "PE-PSO, loss weight, bound", ("model.slack_mode=loss_weight", _FIXED, _EQ5, *_W)),
        Arm(
            "conventional_reshuffled",
            "conventional, reshuffled",
            ("model.slack_mode=pixel_offset", "pso=off", "data.train_batches=reshuffled"),
        ),
        Arm(
            "pso_pixel_reshuffled",
            "PE-PSO, pixel offset, reshuffled",
            ("model.slack_mode=pixel_offset", "data.train_batches=reshuffled", _EQ5, *_W),
        ),
    )
}

#: The preset's arms: the primary comparison's two and the control matched to the swarm. ``--arms``
#: adds the others (``random_pixel``, ``pso_pixel_unbound``, the head-input and loss-weight readings
#: with their controls, the reshuffled pair); the binding question is asked by ``pso_pixel_unbound``
#: (the same batches in the same order, only the particle map differs) rather than by the reshuffled
#: pair, which also changes the batches.
DEFAULT_ARMS = ("conventional", "pso_pixel", "shuffled_pixel")
#: Every arm, in an order that puts each arm after the one it replays (``--arms all``).
ALL_ARMS = (
    "conventional",
    "pso_pixel",
    "shuffled_pixel",
    "random_pixel",
    "pso_pixel_unbound",
    "conventional_input",
    "pso_input",
    "shuffled_input",
    "pso_loss_weight",
    "conventional_reshuffled",
    "pso_pixel_reshuffled",
)

#: (treatment, control, the question it answers). Differences are treatment - control.
COMPARISONS: tuple[tuple[str, str, str], ...] = (
    ("pso_pixel", "conventional", "does PE-PSO (pixel offset) change the result?"),
    ("pso_pixel", "shuffled_pixel", "does the swarm's choice beat its own values dealt at random?"),
    ("pso_pixel", "random_pixel", "does the swarm's choice beat uniform random slack?"),
    ("random_pixel", "conventional", "does random slack (brightness noise) change the result?"),
    ("pso_pixel", "pso_pixel_unbound", "does binding particles to batches matter?"),
    ("pso_pixel_reshuffled", "conventional_reshuffled", "does PE-PSO change the result on reshuffled batches?"),
    ("pso_input", "conventional_input", "does PE-PSO (head input) change the result?"),
    ("pso_input", "shuffled_input", "does the swarm's choice (head input) beat its own values dealt at random?"),
    ("pso_loss_weight", "conventional", "does PE-PSO (loss weight) change the result?"),
)

#: Named before the runs: the primary comparison (its metric, lower is better; the margin as a share
#: of the control's mean, the smallest effect the design must detect at 80% power, two-sided 5%) and
#: the secondary ones, whose p-values are Holm-adjusted as one family. Every other comparison the arms
#: allow is exploratory. These are the mechanism study's; a study of another design names its own
#: (:class:`Design`).
PRIMARY = ("pso_pixel", "conventional")
PRIMARY_METRIC = "test/esa_score"
PRIMARY_MARGIN = 0.03
SECONDARY = (
    ("pso_pixel", "shuffled_pixel"),
    ("pso_pixel", "random_pixel"),
    ("pso_pixel", "pso_pixel_unbound"),
    ("pso_input", "conventional_input"),
    ("pso_loss_weight", "conventional"),
)


@dataclass(frozen=True)
class Design:
    """A paired study's design as it was named before its runs: the primary comparison (treatment,
    control) on ``metric`` with its ``margin``, the secondary comparisons (treatment, control, metric),
    Holm-adjusted as one family, the control every arm is set beside, and the words the report uses.
    ``looks``: the reports of partial results that were committed while the study ran, each (commit, pairs).

    >>> MECHANISM_DESIGN.role("pso_pixel", "shuffled_pixel", "test/esa_score")
    'secondary'
    """

    primary: tuple[str, str]
    secondary: tuple[tuple[str, str, str], ...]
    primary_words: str
    metric: str = PRIMARY_METRIC
    margin: float = PRIMARY_MARGIN
    control: str = "conventional"
    #: The file that pre-registered the design, the commit that added it and that commit's time (UTC,
    #: ISO 8601); empty: pre-registered in code (the mechanism study's constants).
    preregistration: str = ""
    preregistration_commit: str = ""
    preregistration_utc: str = ""
    #: Reports of partial results committed while the study ran: (commit, pairs they held).
    looks: tuple[tuple[str, int], ...] = ()

    def role(self, treatment: str, control: str, metric: str) -> str:
        """ "primary", "secondary" or "exploratory", fixed before the runs: a named secondary's own metric
        is secondary (the primary pair on another domain, say); otherwise the pair's role, for every metric."""
        if (treatment, control, metric) in self.secondary:
            return "secondary"
        if (treatment, control) == self.primary:
            return "primary"
        return "secondary" if (treatment, control) in {(t, c) for t, c, _ in self.secondary} else "exploratory"

    def holm_family(self, row: dict[str, Any]) -> bool:
        """Whether a paired row is one of the named secondary comparisons on its named metric."""
        return (row["treatment"], row["control"], row["metric"]) in self.secondary

    def named(self, pair: tuple[str, str, str]) -> str:
        """A secondary comparison as the report names it (with its metric when not the primary's)."""
        treatment, control, metric = pair
        where = "" if metric == self.metric else f" ({metric})"
        return f"`{treatment}` - `{control}`{where}"


#: The mechanism study (the pixel-offset reading), as pre-registered in code before its runs; its report
#: was committed at 4, 9, 23 and 35 of its 57 pairs while it ran (looks that changed nothing of its plan).
MECHANISM_DESIGN = Design(
    primary=PRIMARY,
    secondary=tuple((a, b, PRIMARY_METRIC) for a, b in SECONDARY),
    primary_words="PE-PSO with the pixel-offset reading of Eq. 6 against the same network without slack",
    looks=(("2dedb31", 4), ("4f1f181", 9), ("4b85193", 23), ("014ca84", 35)),
)


@dataclass(frozen=True)
class PilotPlan:
    """The pairs the primary comparison needs, worked out from a pilot of the same design: the SD of
    the pilot's paired differences at its 80% upper confidence bound (an SD from few pairs is
    uncertain), and the margin as a share of the pilot's control mean.

    >>> plan = PilotPlan(sd=0.02, pairs=8, control_mean=0.35, source="a pilot")
    >>> round(plan.sd_bound, 4), round(plan.effect, 4), plan.planned_pairs
    (0.0271, 0.0105, 55)
    """

    sd: float
    pairs: int
    control_mean: float
    source: str
    margin: float = PRIMARY_MARGIN

    @property
    def sd_bound(self) -> float:
        return sd_upper_bound(self.sd, self.pairs, 0.8)

    @property
    def effect(self) -> float:
        return self.margin * self.control_mean

    @property
    def planned_pairs(self) -> int:
        return pairs_needed(self.sd_bound, self.effect)

    def note(self) -> str:
        """How the number of pairs was worked out, for the report."""
        return (
            f"{self.source}: SD of the {self.pairs} paired ESA differences {self.sd:.4g}, its 80% upper confidence "
            f"bound {self.sd_bound:.4g} (chi-square, {self.pairs - 1} df); {100 * self.margin:.0f}% of the pilot's "
            f"control mean {self.control_mean:.4g} is {self.effect:.4g}; the paired t test (two-sided 5%) detects it "
            f"with 80% power (noncentral t) from {self.planned_pairs} pairs"
        )


#: The pilot the primary comparison's pairs come from (docs/PILOT.md): 8 pairs of pso_pixel and
#: conventional, seeds 100-107, on the design of the study (the same network, fixed batches, the
#: demo's recipe), run on commit a8dd7e9, before the random streams moved to pepso_lightning.seeds
#: (that changed which draws each run makes, not the design whose spread the pilot estimates).
PILOT = PilotPlan(
    sd=0.019811,
    pairs=8,
    control_mean=0.34047,
    source="pilot of 8 pairs (seeds 100-107; docs/PILOT.md)",
)

#: The study's figure, in its figures/ folder.
ARMS_FIGURE = "mechanism_esa_by_seed.png"

MECHANISM_KEYS = [
    ("test/position_error_m", "position error (m)"),
    ("test/orientation_error_deg", "orientation error (deg)"),
    ("test/esa_score", "ESA score"),
]


def mechanism_keys(preset: Any) -> list[tuple[str, str]]:
    """:data:`MECHANISM_KEYS`, the same on each of the preset's further test domains, and the preset's
    scoring rule, if it names one (:mod:`.scoring`)."""
    domains = [
        (key.replace("test/", f"test_{domain}/", 1), f"{label}, {domain}")
        for domain in getattr(preset, "test_domains", ())
        for key, label in MECHANISM_KEYS
    ]
    return MECHANISM_KEYS + domains + score_keys(preset.score, "test")


@dataclass(frozen=True)
class MechanismPreset:
    """The arms, seeds and budget of a mechanism study; overrides apply to every run."""

    name: str
    arms: tuple[str, ...] = DEFAULT_ARMS
    seeds: tuple[int, ...] = tuple(range(8))
    n_images: int = 1200
    epochs: int = 16
    limit_train_batches: int | None = None
    base_overrides: tuple[str, ...] = ()
    user_overrides: tuple[str, ...] = ()
    jobs: int = 2
    torch_threads: int = 1
    #: The largest minimum detectable effect on the ESA score the design aims at, as a fraction of
    #: the conventional score (80% power, two-sided 5%, paired).
    mde_target: float = PRIMARY_MARGIN
    #: The pairs the primary comparison needs (from a pilot; None: not planned) and how that was worked out.
    planned_pairs: int | None = None
    plan_note: str = ""
    notes: str = ""
    #: None, or a scoring rule reported beside the ESA score (:mod:`pepso_lightning.study.scoring`);
    #: the primary comparison stays on the ESA score, the metric its pairs were planned for.
    score: str | None = None
    #: The comparisons named before the runs (:class:`Design`).
    design: Design = MECHANISM_DESIGN
    #: The further test domains every run is tested on from its final weights (``test_<domain>/...``).
    test_domains: tuple[str, ...] = ()
    #: What the images are, and the report's title, in the report's words.
    world: str = "synthetic easy images"
    title: str = "PE-PSO mechanism study"

    def __post_init__(self) -> None:
        check_study_score(self.score)
        unknown = [a for a in self.arms if a not in ARMS]
        if unknown:
            raise ValueError(f"arms must be among {sorted(ARMS)}, got {unknown}")
        if self.design.control not in self.arms:
            raise ValueError(f"arms must include {self.design.control!r} (the control)")
        for i, name in enumerate(self.arms):
            source = ARMS[name].replays
            if source is not None and source not in self.arms[:i]:
                raise ValueError(
                    f"arms: {name!r} replays the slack of {source!r} (its run of the same seed), so the arms must "
                    f"include {source!r} before it"
                )
        check_seeds_and_counts(self, ("n_images", "epochs", "jobs", "torch_threads"))

    def replace(self, **changes: Any) -> MechanismPreset:
        return dataclasses.replace(self, **changes)

    @property
    def comparisons(self) -> list[tuple[str, str, str]]:
        return [c for c in COMPARISONS if c[0] in self.arms and c[1] in self.arms]


def _mechanism_cpu() -> MechanismPreset:
    planned = PILOT.planned_pairs
    return MechanismPreset(
        name="mechanism",
        seeds=tuple(range(planned)),
        planned_pairs=planned,
        plan_note=PILOT.note(),
        base_overrides=_demo_overrides(),
        notes="the demo's model and data, 16 epochs of 120 batches of 8",
    )


def _mechanism_tiny() -> MechanismPreset:
    """The tiny Table 1 preset's seeds, sizes and model (for tests: seconds, meaningless numbers)."""
    tiny = _tiny()
    shared = ("seeds", "n_images", "epochs", "limit_train_batches", "jobs", "base_overrides", "notes")
    return MechanismPreset(name="mechanism-tiny", **{name: getattr(tiny, name) for name in shared})


#: The shifted test domains of the eq6 study, tested from each run's final weights.
EQ6_DOMAINS = ("lightbox_like", "sunlamp_like")
#: PE-PSO as the paper writes Eq. 6 (the slack concatenated with the heads' input), on the physically
#: based world: named in studies/eq6/PREREGISTRATION.md before the study's first run (a test holds the
#: two equal).
EQ6_DESIGN = Design(
    primary=("pso_input", "conventional_input"),
    secondary=(
        ("pso_input", "shuffled_input", PRIMARY_METRIC),
        ("pso_input", "conventional_input", "test_lightbox_like/esa_score"),
        ("pso_input", "conventional_input", "test_sunlamp_like/esa_score"),
    ),
    primary_words="PE-PSO with Eq. 6's slack concatenated with the heads' input, as the paper writes it, against "
    "the same network without slack, on the physically based world",
    control="conventional_input",
    preregistration="studies/eq6/PREREGISTRATION.md",
    preregistration_commit="2ded69994648",
    preregistration_utc="2026-12-22T10:07:18+00:00",
)
#: The eq6 world: the demo's network, data size and budget on PBR renders, tested on three domains.
_EQ6_WORLD = ("data.synthetic_renderer=pbr", f"data.synthetic_test_domains=[{','.join(EQ6_DOMAINS)}]")
_EQ6_WORDS = "PBR images (Mitsuba 3; the synthetic domain), each run also tested on lightbox_like and sunlamp_like"


def _eq6(name: str, arms: tuple[str, ...], seeds: tuple[int, ...], **fields: Any) -> MechanismPreset:
    return MechanismPreset(
        name=name,
        arms=arms,
        seeds=seeds,
        base_overrides=(*_demo_overrides(), *_EQ6_WORLD),
        design=EQ6_DESIGN,
        test_domains=EQ6_DOMAINS,
        world=_EQ6_WORDS,
        title="PE-PSO as the paper writes Eq. 6, on the physically based world",
        notes="the demo's model and data on the PBR world, 16 epochs of 120 batches of 8",
        **fields,
    )


def _eq6_pilot() -> MechanismPreset:
    """The pilot the eq6 study's pairs come from: 8 pairs of its primary arms, seeds 1000-1007 (none of
    the study's), the same design and code."""
    preset = _eq6("eq6-pilot", ("conventional_input", "pso_input"), tuple(range(1000, 1008)))
    # Its comparisons were named in code (EQ6_DESIGN, commit 6359b4f) before it ran; the study's file came
    # after it, from its numbers, so the pilot's record must not claim that file.
    return preset.replace(
        design=dataclasses.replace(EQ6_DESIGN, preregistration="", preregistration_commit="", preregistration_utc="")
    )


#: The eq6 study's arms: its control, PE-PSO, and the matched control of the swarm's choice.
EQ6_ARMS = ("conventional_input", "pso_input", "shuffled_input")

#: The pilot the eq6 study's pairs come from (``studies/eq6-pilot/``): 8 pairs of its primary arms,
#: seeds 1000-1007 (none of the study's), run on commit c067afa, whose design and world are the study's.
EQ6_PILOT = PilotPlan(
    sd=0.027161,
    pairs=8,
    control_mean=0.55069,
    source="pilot of 8 pairs (seeds 1000-1007, commit c067afa; studies/eq6-pilot)",
)


def _eq6_study() -> MechanismPreset:
    """The eq6 study as studies/eq6/PREREGISTRATION.md names it (a test holds the two equal)."""
    planned = EQ6_PILOT.planned_pairs
    seeds = tuple(range(planned))
    return _eq6("eq6", EQ6_ARMS, seeds, planned_pairs=planned, plan_note=EQ6_PILOT.note())


def _eq6_tiny() -> MechanismPreset:
    """The eq6 design at the tiny preset's size (for tests: seconds, meaningless numbers)."""
    tiny = _tiny()
    sizes = {name: getattr(tiny, name) for name in ("seeds", "n_images", "epochs", "limit_train_batches", "jobs")}
    preset = _eq6("eq6-tiny", EQ6_ARMS, **sizes)
    return preset.replace(base_overrides=(*tiny.base_overrides, *_EQ6_WORLD), notes=tiny.notes)


MECHANISM_PRESETS = {
    "mechanism": _mechanism_cpu,
    "mechanism-tiny": _mechanism_tiny,
    "eq6": _eq6_study,
    "eq6-pilot": _eq6_pilot,
    "eq6-tiny": _eq6_tiny,
}


def get_mechanism_preset(name: str) -> MechanismPreset:
    if name not in MECHANISM_PRESETS:
        raise ValueError(f"preset must be one of {sorted(MECHANISM_PRESETS)}, got {name!r}")
    return MECHANISM_PRESETS[name]()


def plan_mechanism_runs(
    preset: MechanismPreset, study_dir: str | Path, cache_dir: str | Path | None = None
) -> list[RunSpec]:
    """Every run, seed by seed (all arms of the first seed first)."""
    base = base_overrides(preset, cache_dir)
    data = [f"data.synthetic_n={preset.n_images}", "data.synthetic_variant=easy"]
    budget = _budget(preset.epochs, preset.limit_train_batches, checkpoint=False)
    runs = []
    for seed in preset.seeds:
        for name in preset.arms:
            replayed: tuple[str, ...] = ()
            after: tuple[str, ...] = ()
            source = ARMS[name].replays
            if source is not None:
                after = (f"{source}/seed{seed}",)
                history = pso_history_path(study_run_dir(Path(study_dir).resolve(), after[0]))
                replayed = (f"pso.history={_quote(str(history))}",)
            arm = (*ARMS[name].overrides, *replayed)
            overrides = (*base, *data, *arm, *seed_overrides(seed), *budget, *preset.user_overrides)
            runs.append(RunSpec(f"{name}/seed{seed}", "grid", name, seed, "user", None, overrides, after))
    return runs


def summarise_mechanism(preset: MechanismPreset, runs: Sequence[RunSpec], study_dir: str | Path) -> dict[str, Any]:
    """Per arm and seed the test errors, ESA score and fit time; per comparison the paired statistics
    and the minimum detectable effect (80% power, two-sided 5%) from the spread of its differences."""
    per_arm: dict[str, dict[int, dict[str, float]]] = {}
    results = load_results(runs, study_dir)
    missing = [spec.run_id for spec in runs if spec.run_id not in results]
    for spec in runs:
        if spec.run_id in results:
            result = results[spec.run_id]
            values = {k: _num(result["test"].get(k)) for k, _ in mechanism_keys(preset)}
            values["fit_time_s"] = _num(result.get("fit_time_s"))
            per_arm.setdefault(spec.case, {})[spec.seed] = values
    paired = []
    for treatment, control, question in preset.comparisons:
        a, b = per_arm.get(control, {}), per_arm.get(treatment, {})
        seeds = sorted(set(a) & set(b))
        if len(seeds) < 2:
            continue
        for key, label in mechanism_keys(preset):
            s = paired_summary([a[x][key] for x in seeds], [b[x][key] for x in seeds])
            diffs = [b[x][key] - a[x][key] for x in seeds]
            sd = statistics.stdev(diffs)
            mde = minimum_detectable_effect(sd, len(seeds))
            paired.append(
                {
                    "treatment": treatment,
                    "control": control,
                    "question": question,
                    "role": preset.design.role(treatment, control, key),
                    "metric": key,
                    "label": label,
                    **s.as_dict(),
                    "t_p_value": paired_t_p_value(diffs),
                    **dataclasses.asdict(bounds(diffs)),
                    "sd_difference": sd,
                    "mde": mde,
                    "mde_relative": mde / s.mean_control if s.mean_control else math.nan,
                }
            )
    summary_slack = swarm_slack_by_epoch(
        [results[s.run_id] for s in runs if s.case == preset.design.primary[0] and s.run_id in results]
    )
    secondary = [r for r in paired if preset.design.holm_family(r)]
    for row, adjusted in zip(secondary, holm([r["t_p_value"] for r in secondary]), strict=True):
        row["holm_p_value"] = adjusted
    return {"per_arm": per_arm, "paired": paired, "missing": missing, "slack": summary_slack}


#: The paper's Table 4 (case 3, batch 4): (mean, SD) of each slack element over the particles, epochs
#: 1, 50 and 100 of 100.
PAPER_TABLE4 = {
    "epoch 1": ((0.9910, 7.2056), (0.9119, 6.7317), (-1.3849, 6.2698), (1.6168, 7.3208)),
    "epoch 50": ((0.6607, 1.2528), (1.5065, 1.4761), (-4.3527, 1.4546), (4.0583, 1.2990)),
    "epoch 100": ((-1.0213, 1.4733), (1.0754, 1.2136), (-4.7126, 1.1934), (4.0312, 1.2177)),
}


def swarm_slack_by_epoch(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The swarm's slack per element at its first, middle and last epoch (``pso/slack_mean/<i>`` and
    ``pso/slack_std/<i>`` over the particles, logged at each epoch end), averaged over the runs."""
    records = [[r for r in result["epochs"] if "pso/slack_mean/0" in r] for result in results]
    records = [r for r in records if r]
    if not records:
        return {}
    count = min(len(r) for r in records)
    out: dict[str, Any] = {"runs": len(records)}
    for label, index in (("first", 0), ("middle", (count - 1) // 2), ("last", count - 1)):
        first = records[0][index]
        elements = sorted(int(k.rsplit("/", 1)[1]) for k in first if k.startswith("pso/slack_mean/"))
        out[label] = {
            "epoch": int(first["epoch"]),
            "mean": [statistics.fmean(r[index][f"pso/slack_mean/{i}"] for r in records) for i in elements],
            "std": [statistics.fmean(r[index].get(f"pso/slack_std/{i}", math.nan) for r in records) for i in elements],
        }
    return out


def slack_table_lines(slack: dict[str, Any], arm: str = PRIMARY[0]) -> list[str]:
    """Our Table 4 beside the paper's: each slack element's mean and SD over the particles."""
    if not slack:
        return []
    ours = [slack[k] for k in ("first", "middle", "last")]
    head = "| element | " + " | ".join(f"ours, epoch {o['epoch'] + 1}: mean, SD" for o in ours) + " |"
    lines = [
        "## The swarm's slack beside the paper's Table 4",
        "",
        f"Mean and SD over the particles of each slack element of `{arm}` at the end of its first, middle "
        f"and last epoch (averaged over {slack['runs']} seeds; batch 8, so 8 elements), and the paper's Table 4 "
        "(case 3, batch 4, epochs 1, 50 and 100 of 100). Our initial positions are uniform on [LB, UB] = [-20, 20] "
        "(SD 40 / sqrt(12) = 11.5) and unmoved in the first epoch, so our first epoch shows that SD; the paper's "
        "epoch-1 SDs of 6.3-7.3 are smaller than a uniform draw on [-20, 20] can give, so its initial positions, or "
        "the moment it measured, differ from ours in a way the paper does not state.",
        "",
        head,
        "| --- |" + " ---: |" * len(ours),
    ]
    for i in range(len(ours[0]["mean"])):
        cells = [f"{o['mean'][i]:+.2f}, {o['std'][i]:.2f}" for o in ours]
        lines.append(f"| ξ{i + 1} | " + " | ".join(cells) + " |")
    lines += ["", "| element | " + " | ".join(f"paper, {k}: mean, SD" for k in PAPER_TABLE4) + " |"]
    lines.append("| --- |" + " ---: |" * len(PAPER_TABLE4))
    for i in range(4):
        lines.append(
            f"| ξ{i + 1} | " + " | ".join(f"{v[i][0]:+.2f}, {v[i][1]:.2f}" for v in PAPER_TABLE4.values()) + " |"
        )
    return [*lines, ""]


def comparison_role(treatment: str, control: str) -> str:
    """The mechanism design's role of a pair (:meth:`Design.role`)."""
    return MECHANISM_DESIGN.role(treatment, control, PRIMARY_METRIC)


def _pct(value: float) -> str:
    return "-" if math.isnan(value) else f"{100 * value:+.1f}%"


def _arm_table(preset: MechanismPreset, per_arm: dict[str, dict[int, dict[str, float]]]) -> list[str]:
    keys = mechanism_keys(preset)
    head = "| arm | " + " | ".join(label for _, label in keys) + " | fit time (s) |"
    lines = [head, "| --- |" + " ---: |" * (len(keys) + 1)]
    for name in preset.arms:
        by_seed = per_arm.get(name, {})
        if not by_seed:
            continue
        cells = []
        for key, _ in [*keys, ("fit_time_s", "")]:
            mean, sd = _mean_sd([v[key] for v in by_seed.values()])
            cells.append(f"{_fmt(mean, 3)}" if key == "fit_time_s" else f"{_fmt(mean)} ± {_fmt(sd, 2)}")
        lines.append(f"| {ARMS[name].label} (`{name}`, n={len(by_seed)}) | " + " | ".join(cells) + " |")
    return lines


def _interval_reading(row: dict[str, Any], lower_is_better: bool) -> str:
    lo, hi = row["ci_low"], row["ci_high"]
    if math.isnan(lo):
        return "one pair: no interval"
    if lo <= 0 <= hi:
        return "the interval includes zero: no difference detected"
    better = (hi < 0) == lower_is_better
    return f"the interval excludes zero: {row['treatment']} {'better' if better else 'worse'} than {row['control']}"


def mechanism_verdict(preset: MechanismPreset, summary: dict[str, Any]) -> list[str]:
    """Lines of the verdict: each comparison's ESA reading, the multiplicity and the power."""
    rows = [r for r in summary["paired"] if r["metric"] == "test/esa_score"]
    if not rows:
        return ["No comparison has two complete pairs yet."]
    m = len(rows)
    n = min(r["n"] for r in rows)
    lines = [
        f"{m} comparisons of the ESA score (lower is better), each with its own 95% interval (no correction "
        f"for multiplicity): with {m} of them, about {0.05 * m:.2g} would exclude zero by chance alone if no arm "
        f"differed; a Bonferroni reading asks p < {0.05 / m:.2g}. With {n} pairs the sign-flip p is "
        f"{sign_flip_method(n)}.",
        "",
    ]
    for r in rows:
        lines.append(
            f"- **{r['question']}** `{r['treatment']}` - `{r['control']}` ({r['n']} pairs): "
            f"{_fmt(r['mean_difference'])} ({_pct(r['relative_change'])}), 95% CI "
            f"[{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}], p = {_fmt(r['p_value'], 3)}; "
            f"{_interval_reading(r, True)}. Minimum detectable effect {_fmt(r['mde'])} "
            f"({100 * r['mde_relative']:.1f}% of the control's score); "
            f"{_pairs_for_target(r, preset.mde_target)}."
        )
    worst = max(r["mde_relative"] for r in rows)
    best = min(r["mde_relative"] for r in rows)
    target = preset.mde_target
    allowed = max(-r["ci_low"] / r["mean_control"] for r in rows if r["mean_control"])
    lines += [
        "",
        f"Power: the minimum detectable effects on the ESA score (80% power, two-sided 5%, paired, from the "
        f"measured spread of each comparison's differences) run from {100 * best:.1f}% to {100 * worst:.1f}% of "
        f"the control's score; the design aimed at {100 * target:.0f}%: "
        + (
            "met."
            if worst <= target
            else "not met at this number of seeds (the pairs each comparison would need at its measured "
            "spread are given above)."
        )
        + f" The largest improvement any interval still allows is {100 * max(allowed, 0.0):.1f}% of the "
        "control's score.",
    ]
    return lines


def _pairs_for_target(row: dict[str, Any], target: float) -> str:
    """How many pairs the measured spread would need for a minimum detectable effect of ``target``."""
    if not row["mean_control"] or not row["sd_difference"] > 0:
        return "the spread is zero"
    try:
        n = pairs_needed(row["sd_difference"], target * row["mean_control"])
    except ValueError:
        return f"{100 * target:.0f}% would need more than 10000 pairs at this spread"
    return f"{100 * target:.0f}% would need {n} pairs at this spread"


def plot_arms(preset: MechanismPreset, per_arm: dict[str, dict[int, dict[str, float]]], path: Path) -> bool:
    """Test ESA score of every run, one column per arm, one line per seed (the pairing); False when
    there is nothing to draw."""
    arms = [a for a in preset.arms if per_arm.get(a)]
    if not arms:
        return False
    with figure(path, figsize=(1.5 + 1.3 * len(arms), 3.8)) as (_, ax):
        for seed in preset.seeds:
            points = [(i, per_arm[a][seed]["test/esa_score"]) for i, a in enumerate(arms) if seed in per_arm[a]]
            if points:
                ax.plot(*zip(*points, strict=True), marker="o", ms=4, lw=0.8, alpha=0.7, label=f"seed {seed}")
        ax.set_xticks(range(len(arms)), arms, rotation=25, ha="right", fontsize=8)
        ax.set_ylabel("test ESA score (lower is better)")
        ax.grid(alpha=0.3)
        legend(ax, fontsize=6, ncol=2)
    return True


def _share(value: float, control: float) -> str:
    return f"{100 * value / control:.1f}%" if control else "-"


def primary_row(summary: dict[str, Any], metric: str, design: Design = MECHANISM_DESIGN) -> dict[str, Any] | None:
    """The primary comparison's paired row of ``metric``, or None before its first complete pairs."""
    pair = design.primary
    return next(
        (r for r in summary["paired"] if (r["treatment"], r["control"]) == pair and r["metric"] == metric), None
    )


def preregistered_lines(preset: MechanismPreset, summary: dict[str, Any]) -> list[str]:
    """The primary comparison as it was named before the runs, with what its pairs show: the effect,
    its 95% interval, both tests, the minimum detectable effect reached against the margin, the TOST
    margin and the one-sided bounds; then the Holm-adjusted secondary comparisons."""
    design = preset.design
    treatment, control = design.primary
    planned = preset.planned_pairs
    lines = [
        "## The pre-registered comparison",
        "",
        f"Named before the runs{_where(design)}: `{treatment}` - `{control}` ({design.primary_words}), test ESA "
        f"score (lower is better); the design is to detect "
        f"{100 * design.margin:.0f}% of the control's score with 80% power (two-sided paired t test, 5%). "
        f"Secondary comparisons (their p-values Holm-adjusted as one family of {len(design.secondary)}): "
        + ", ".join(design.named(pair) for pair in design.secondary)
        + "; every other comparison is exploratory.",
        "",
        f"Planned pairs: {planned if planned is not None else 'none (no pilot)'}"
        + (f" ({preset.plan_note})" if preset.plan_note else "")
        + ".",
        "",
    ]
    row = primary_row(summary, design.metric, design)
    if row is None:
        return [*lines, "No complete pair of the primary comparison yet.", ""]
    c = row["mean_control"]
    reached = "reached" if row["mde_relative"] <= design.margin else "not reached"
    ran = f"{row['n']} of {planned} planned" if planned is not None else f"{row['n']}"
    lines += [
        f"Pairs run: {ran}. Difference {_fmt(row['mean_difference'])} ({_pct(row['relative_change'])} of the "
        f"control's {_fmt(c)}), 95% CI [{_fmt(row['ci_low'])}, {_fmt(row['ci_high'])}]; paired t p = "
        f"{_fmt(row['t_p_value'], 3)}, sign-flip p = {_fmt(row['p_value'], 3)} ({sign_flip_method(row['n'])}). "
        f"At the measured SD of the differences ({_fmt(row['sd_difference'])}) the "
        f"minimum detectable effect (noncentral t, 80% power) is {_fmt(row['mde'])} = {_share(row['mde'], c)} "
        f"of the control: the {100 * design.margin:.0f}% goal is {reached}.",
        "",
        f"What the interval allows (one-sided 95% bounds): {_allowed(row)}. Equivalence (TOST, two one-sided "
        f"5% tests, the 90% interval): shown for any margin "
        f"of at least {_fmt(row['tost_margin'])} = {_share(row['tost_margin'], c)}"
        + (
            f"; within the {100 * design.margin:.0f}% margin: "
            + ("shown." if row["tost_margin"] < design.margin * c else "not shown.")
        ),
        "",
    ]
    return lines + _secondary_lines(summary, design)


def _where(design: Design) -> str:
    """Where the design was named, when it has a file of its own (the mechanism study's lives in code)."""
    return f" (in `{design.preregistration}`)" if design.preregistration else ""


def record_lines(design: Design, provenance: dict[str, dict[str, Any] | None], pairs: int | None) -> list[str]:
    """The study's record: where and when its design was named, whether every run came after that and
    from committed code, and every look at partial results that was committed (with its pair count)."""
    finished = {run: record for run, record in provenance.items() if record}
    if design.preregistration:
        after = [r for r in finished.values() if str(r.get("finished_utc", "")) > design.preregistration_utc]
        clean = [r for r in finished.values() if "uncommitted" not in str(r.get("code", "uncommitted"))]
        named = (
            f"Pre-registered in `{design.preregistration}`, committed at {design.preregistration_commit} "
            f"({design.preregistration_utc}). Of the {len(provenance)} finished runs, {len(finished)} have a "
            f"provenance record; {len(after)} of them finished after that commit and {len(clean)} ran committed "
            f"code (no uncommitted change to the package's sources; the code of each is listed above)."
        )
    else:
        named = "Pre-registered in code (the constants of `study/mechanism.py`) before the first run, not in a file."
    looks = ", ".join(f"{n} pairs (commit {commit})" for commit, n in design.looks)
    committed = (
        f"Reports of partial results committed while the study ran ({len(design.looks)}): {looks}; none changed "
        "the plan (the number of pairs was fixed before the first run)."
        if design.looks
        else "No report of partial results was committed while the study ran."
    )
    final = f" This report holds {pairs} pairs." if pairs is not None else ""
    return ["## The record", "", named, "", *machine_lines(provenance, design.primary), committed + final, ""]


def _allowed(row: dict[str, Any]) -> str:
    """The one-sided 95% bounds of a row in words: the largest improvement and harm they allow."""
    c = row["mean_control"]
    if row["lower"] > 0:
        improvement = f"no improvement at all (the lower bound is a harm of {_share(row['lower'], c)})"
    else:
        improvement = f"no improvement larger than {_share(-row['lower'], c)}"
    if row["upper"] < 0:
        harm = f"no harm at all (the upper bound is an improvement of {_share(-row['upper'], c)})"
    else:
        harm = f"no harm larger than {_share(row['upper'], c)}"
    return f"{improvement} and {harm} of the control's score"


def _secondary_lines(summary: dict[str, Any], design: Design = MECHANISM_DESIGN) -> list[str]:
    """The secondary comparisons that have pairs, with their Holm-adjusted p-values, and the named ones
    whose arms did not run."""
    secondary = [r for r in summary["paired"] if "holm_p_value" in r]
    ran = {(r["treatment"], r["control"], r.get("metric", design.metric)) for r in secondary}
    absent = [pair for pair in design.secondary if pair not in ran]
    lines = []
    if absent:
        # Holm over the tests made: a comparison that did not run cannot make a false finding.
        lines += [
            f"Of the {len(design.secondary)} named secondary comparisons, {len(ran)} had both arms in this study; "
            f"not run here: " + ", ".join(design.named(pair) for pair in absent) + " (`--arms` adds their arms). "
            f"Holm adjusts over the {len(ran)} that ran.",
            "",
        ]
    if not secondary:
        return lines
    lines += [f"Secondary comparisons ({_metric_words(design.metric)}):", ""]
    lines += [
        f"- {design.named((r['treatment'], r['control'], r.get('metric', design.metric)))} ({r['n']} pairs): "
        f"{_fmt(r['mean_difference'])} "
        f"({_pct(r['relative_change'])}), 95% CI [{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}], t p = "
        f"{_fmt(r['t_p_value'], 3)}, Holm-adjusted p = {_fmt(r['holm_p_value'], 3)}; one-sided 95% bounds: "
        f"{_allowed(r)}; MDE {_share(r['mde'], r['mean_control'])}."
        for r in secondary
    ]
    return [*lines, ""]


def _metric_words(metric: str) -> str:
    return "test ESA score" if metric == "test/esa_score" else metric


def _head(
    preset: MechanismPreset, runs: Sequence[RunSpec], summary: dict[str, Any], invocation: Invocation
) -> list[str]:
    """The title, the invocation, the design and the arms."""
    facts = [
        f"Runs finished: {len(runs) - len(summary['missing'])} of {len(runs)}.",
        f"Seeds: {', '.join(map(str, preset.seeds))}; {preset.epochs} epochs"
        + (f" x {preset.limit_train_batches} batches" if preset.limit_train_batches else " over every batch")
        + f"; {preset.n_images} {preset.world}; {preset.jobs} worker process(es) of "
        f"{preset.torch_threads} torch thread(s).",
        f"Overrides of every run: `{' '.join(preset.base_overrides + preset.user_overrides)}`.",
    ]
    title = f"{preset.title}, preset `{preset.name}`"
    lines = report_head(title, invocation, facts, "the invocation that made the runs")
    lines += ["Arms (each differs from the one it is compared with in one thing):", ""]
    return lines + [f"- `{name}`: {ARMS[name].label}: `{' '.join(ARMS[name].overrides)}`" for name in preset.arms]


def _p_method(summary: dict[str, Any]) -> str:
    """How the table's sign-flip p-values were got: exact, sampled, or each by its number of pairs."""
    sizes = sorted({r["n"] for r in summary["paired"]})
    if not sizes:
        return f"exact up to {SIGN_FLIP_EXACT_MAX_N} pairs"
    if max(sizes) <= SIGN_FLIP_EXACT_MAX_N:
        return "exact"
    if min(sizes) > SIGN_FLIP_EXACT_MAX_N:
        return sign_flip_method(max(sizes))
    return f"exact up to {SIGN_FLIP_EXACT_MAX_N} pairs; with more, {sign_flip_method(max(sizes))}"


def _results(preset: MechanismPreset, summary: dict[str, Any], baseline: dict[str, float] | None) -> list[str]:
    """The per-arm table, the constant guess, and the table of paired differences."""
    lines = [
        "",
        "## Test set, per arm (mean ± standard deviation over seeds)",
        "",
        *_arm_table(preset, summary["per_arm"]),
    ]
    if baseline:
        lines += [
            "",
            f"Constant guess (mean training position and attitude) on the same test set: position "
            f"{_fmt(baseline['test/position_error_m'])} m, orientation {_fmt(baseline['test/orientation_error_deg'])} "
            f"deg, ESA score {_fmt(baseline['test/esa_score'])}.",
        ]
    lines += [
        "",
        "## Paired differences (treatment - control, paired by seed)",
        "",
        f"95% t interval, two-sided sign-flip permutation p ({_p_method(summary)}), and the minimum detectable "
        "effect (MDE) of the paired t test at 80% power, two-sided 5% (noncentral t, from the SD of the "
        "differences). Negative differences mean lower error.",
        "",
        "| treatment - control | metric | pairs | control | treatment | difference | 95% CI | relative | p | MDE |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
    ]
    for r in summary["paired"]:
        lines.append(
            f"| `{r['treatment']}` - `{r['control']}` | {r['label']} | {r['n']} | {_fmt(r['mean_control'])} | "
            f"{_fmt(r['mean_treatment'])} | {_fmt(r['mean_difference'])} | [{_fmt(r['ci_low'])}, "
            f"{_fmt(r['ci_high'])}] | {_pct(r['relative_change'])} | {_fmt(r['p_value'], 3)} | "
            f"{_fmt(r['mde'])} ({100 * r['mde_relative']:.1f}%) |"
        )
    return lines


def _verdict(preset: MechanismPreset, summary: dict[str, Any]) -> list[str]:
    """The verdict, metric by metric, the paper's own changes, and the unfinished runs."""
    lines = [
        "",
        "## Verdict",
        "",
        *mechanism_verdict(preset, summary),
        "",
        "What the intervals show, metric by metric (treatment minus control; a lower value is better for "
        "every metric):",
        "",
        *metric_by_metric(summary["paired"], lambda r: f"{r['treatment']} - {r['control']}"),
        "",
        PAPER_CHANGES,
        "",
        *single_run_lines(summary, preset.design),
    ]
    if summary["missing"]:
        lines += [f"Unfinished runs: {', '.join(summary['missing'])}.", ""]
    return lines


#: The paper's single-run changes on the test set from COCO weights (its case 3, w = 0.3).
PAPER_TEST_CHANGES = (("test/position_error_m", -0.131), ("test/orientation_error_deg", -0.291))


def single_run_lines(summary: dict[str, Any], design: Design = MECHANISM_DESIGN) -> list[str]:
    """Like with like: the paper's single-run test-set changes beside the 95% prediction interval of
    one new pair of the primary comparison (a single run's change, relative to our control's mean)."""
    lines = []
    for metric, change in PAPER_TEST_CHANGES:
        row = primary_row(summary, metric, design)
        if row is None or not row["mean_control"] or math.isnan(row.get("prediction_low", math.nan)):
            continue
        lines.append(f"- {row['label']}: {prediction_reading(change, row)}")
    if not lines:
        return []
    head = (
        f"The paper's changes are single runs; like with like, the 95% prediction interval of one new pair of "
        f"`{design.primary[0]}` - `{design.primary[1]}` beside its test-set changes from COCO weights (ours start "
        f"from random weights, a smaller network and a synthetic set: a reading, not a replication):"
    )
    return [head, "", *lines, ""]


def write_mechanism_report(
    preset: MechanismPreset, runs: Sequence[RunSpec], study_dir: str | Path, invocation: Invocation
) -> Path:
    """Writes ``report.md``, its figure and ``summary.json`` (with the invocation's wall time and run
    times); returns the report's path."""
    study = Path(study_dir)
    summary = summarise_mechanism(preset, runs, study)
    lines = _head(preset, runs, summary, invocation) + ["", *preregistered_lines(preset, summary)]
    row = primary_row(summary, preset.design.metric, preset.design)
    lines += record_lines(preset.design, invocation.provenance, None if row is None else row["n"])
    lines += _results(preset, summary, invocation.baseline)
    if plot_arms(preset, summary["per_arm"], study / FIGURES_DIR / ARMS_FIGURE):
        caption = "Test ESA score of every run, one line per seed (the pairing):"
        lines += ["", *figure_lines(caption, "ESA score by arm and seed", ARMS_FIGURE)]
    lines += ["", *slack_table_lines(summary.get("slack", {}), preset.design.primary[0])]
    lines += _verdict(preset, summary)
    per_arm = {a: {str(s): v for s, v in d.items()} for a, d in summary["per_arm"].items()}
    return write_study_files(study, {**summary, "per_arm": per_arm, **invocation.record()}, lines)


#: Keys the arms set (beside those of the Table 1 study): a user value would make arms equal.
ARM_KEYS = ("model.slack_mode", "data.train_batches", "pso")
