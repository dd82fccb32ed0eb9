"""`pepso study --preset mechanism`: arms, pairing, power, and an end-to-end tiny study."""

from __future__ import annotations

import json
import math

import pytest
from hydra.utils import instantiate

from pepso_lightning import PSOSlackCallback
from pepso_lightning.callbacks.random_slack import RandomSlackCallback
from pepso_lightning.cli.study import main
from pepso_lightning.errors import InputError
from pepso_lightning.study.mechanism import (
    ARMS,
    DEFAULT_ARMS,
    get_mechanism_preset,
    mechanism_verdict,
    plan_mechanism_runs,
)
from pepso_lightning.study.runner import compose_run_config
from pepso_lightning.study.stats import central_minimum_detectable_effect, minimum_detectable_effect, pairs_needed


def test_minimum_detectable_effect_by_hand():
    # (t(0.975, n-1) + t(0.80, n-1)) * sd / sqrt(n), t values from a printed table (e.g. NIST/SEMATECH
    # e-Handbook 1.3.6.7.2): df 9: 2.262 and 0.883; df 4: 2.776 and 0.941; df 7: 2.365 and 0.896.
    assert central_minimum_detectable_effect(1.0, 10) == pytest.approx((2.262 + 0.883) / math.sqrt(10), abs=1e-3)
    assert central_minimum_detectable_effect(0.01, 5) == pytest.approx((2.776 + 0.941) * 0.01 / math.sqrt(5), abs=1e-5)
    assert central_minimum_detectable_effect(0.007, 8) == pytest.approx(
        (2.365 + 0.896) * 0.007 / math.sqrt(8), abs=1e-5
    )
    # The noncentral-t value is larger: by about 5% at 3 pairs and 0.3% at 8.
    assert minimum_detectable_effect(1.0, 3) / central_minimum_detectable_effect(1.0, 3) == pytest.approx(
        1.054, abs=2e-3
    )
    assert minimum_detectable_effect(1.0, 8) / central_minimum_detectable_effect(1.0, 8) == pytest.approx(
        1.003, abs=1e-3
    )
    assert minimum_detectable_effect(0.007, 8, power=0.9) > minimum_detectable_effect(0.007, 8)
    assert math.isnan(minimum_detectable_effect(1.0, 1))
    # The fewest pairs: at sd 0.007 an effect of 0.0093 needs 7 (MDE 0.00887), 6 are not enough (0.00998).
    assert pairs_needed(0.007, 0.0093) == 7


def test_plan_pairs_every_arm_by_seed_in_seed_major_order(tmp_path):
    preset = get_mechanism_preset("mechanism")
    # The pilot's SD 0.019811 at its 80% bound, 0.019811 * sqrt(7 / 3.822) = 0.02681, against 3% of 0.34047:
    # dz = 0.010214 / 0.02681 = 0.381, which the noncentral t (as G*Power computes it) puts at 57 pairs.
    assert preset.arms == DEFAULT_ARMS and preset.planned_pairs == 57 and preset.epochs == 16
    assert preset.seeds == tuple(range(57))
    preset = preset.replace(seeds=tuple(range(8)))
    runs = plan_mechanism_runs(preset, tmp_path)
    assert len(runs) == len(DEFAULT_ARMS) * 8
    assert [r.seed for r in runs[: len(DEFAULT_ARMS)]] == [0] * len(DEFAULT_ARMS)  # seed 0 complete first
    assert [r.case for r in runs[: len(DEFAULT_ARMS)]] == list(DEFAULT_ARMS)
    for run in runs:
        assert f"seed={run.seed}" in run.overrides and "data.seed=${seed}" in run.overrides
        assert "trainer.max_epochs=16" in run.overrides and "trainer.limit_train_batches=null" in run.overrides
        assert run.run_id == f"{run.case}/seed{run.seed}"
    # Within a seed the arms differ only by their own overrides.
    seed0 = [r for r in runs if r.seed == 0]
    common = set.intersection(*(set(r.overrides) for r in seed0))
    for run in seed0:
        own = set(ARMS[run.case].overrides)
        if ARMS[run.case].replays:  # the control matched to the swarm replays its treatment's run of the seed
            source = f"{ARMS[run.case].replays}/seed0"
            assert run.after == (source,)
            own.add(f"pso.history='{tmp_path.resolve() / 'runs' / source / 'logs' / 'pso_history.pt'}'")
        else:
            assert run.after == ()
        assert set(run.overrides) - common <= own
    assert any(run.after for run in seed0)


@pytest.mark.parametrize(
    "arm, callback, slack_mode, train_batches, particle_key",
    [
        ("conventional", None, "pixel_offset", "fixed", None),
        ("conventional_input", None, "input", "fixed", None),
        ("pso_pixel", PSOSlackCallback, "pixel_offset", "fixed", "pso_particle"),
        ("pso_pixel_unbound", PSOSlackCallback, "pixel_offset", "fixed", None),
        ("random_pixel", RandomSlackCallback, "pixel_offset", "fixed", None),
        ("pso_input", PSOSlackCallback, "input", "fixed", "pso_particle"),
        ("pso_loss_weight", PSOSlackCallback, "loss_weight", "fixed", "pso_particle"),
        ("conventional_reshuffled", None, "pixel_offset", "reshuffled", None),
        ("pso_pixel_reshuffled", PSOSlackCallback, "pixel_offset", "reshuffled", "pso_particle"),
    ],
)
def test_each_arm_composes_to_what_it_says(tmp_path, arm, callback, slack_mode, train_batches, particle_key):
    preset = get_mechanism_preset("mechanism").replace(arms=tuple(ARMS), seeds=(3,))
    spec = next(r for r in plan_mechanism_runs(preset, tmp_path) if r.case == arm)
    cfg = compose_run_config(spec.overrides)
    assert cfg.model.slack_mode == slack_mode and cfg.data.train_batches == train_batches
    assert cfg.seed == 3 and cfg.data.seed == 3
    if callback is None:
        assert "_target_" not in (cfg.get("pso") or {})
        return
    made = instantiate(cfg.pso)
    assert type(made) is callback
    if callback is PSOSlackCallback:
        assert made.fitness_keys == ("loss", "loss_position", "loss_orientation")  # Eq. 5
        assert (made.config.omega, made.config.omega_damp) == (0.3, 0.5)
        assert made.particle_key == particle_key
    else:
        assert (made.lower, made.upper) == (-20.0, 20.0)


def test_the_matched_control_needs_the_arm_it_replays(tmp_path):
    with pytest.raises(InputError, match="replays the slack of 'pso_pixel'.*must include 'pso_pixel'"):
        main(["--preset", "mechanism-tiny", "--out", str(tmp_path), "--arms", "shuffled_pixel", "conventional"])
    assert not (tmp_path / "runs").exists()


def test_overrides_the_arms_set_are_refused(tmp_path, capsys):
    for override in ("model.slack_mode=input", "data.train_batches=fixed", "pso.omega=0.5"):
        with pytest.raises(InputError, match="arms set|study sets"):
            main(["--preset", "mechanism-tiny", "--out", str(tmp_path), "--", override])
    with pytest.raises(InputError, match="--cases"):
        main(["--preset", "mechanism-tiny", "--out", str(tmp_path), "--cases", "c1", "c3"])
    with pytest.raises(InputError, match="--arms: only the mechanism presets"):
        main(["--preset", "tiny", "--out", str(tmp_path), "--arms", "conventional"])


def test_verdict_counts_comparisons_and_states_power():
    preset = get_mechanism_preset("mechanism-tiny")
    row = dict(
        metric="test/esa_score",
        n=8,
        treatment="pso_pixel",
        control="conventional",
        question="q?",
        mean_difference=0.02,
        relative_change=0.0625,
        ci_low=0.01,
        ci_high=0.03,
        p_value=0.0078,
        mde=0.012,
        mde_relative=0.0375,
        mean_control=0.32,
        sd_difference=0.011,
    )
    lines = "\n".join(
        mechanism_verdict(
            preset, {"paired": [row, {**row, "treatment": "pso_input", "ci_low": -0.01, "mde_relative": 0.02}]}
        )
    )
    assert "2 comparisons" in lines and "p < 0.025" in lines
    assert "sign-flip p is exact: all 256 sign patterns, the floor with 8 pairs 0.00781" in lines
    assert "pso_pixel worse than conventional" in lines and "includes zero" in lines
    assert "run from 2.0% to 3.8% of the control's score; the design aimed at 3%: not met" in lines
    # sd 0.011 against 3% of 0.32 = 0.0096: (t(.975, n-1) + t(.8, n-1)) * 0.011 / sqrt(n) <= 0.0096 first at n = 13
    # (n = 12: (2.201 + 0.876) * 0.011 / 3.464 = 0.00977; n = 13: (2.179 + 0.873) * 0.011 / 3.606 = 0.00931)
    assert "3% would need 13 pairs at this spread" in lines
    assert "largest improvement any interval still allows is 3.1%" in lines  # -(-0.01) / 0.32


def test_tiny_mechanism_study_end_to_end(tmp_path):
    study, cache = tmp_path / "study", tmp_path / "cache"
    argv = [
        "--preset",
        "mechanism-tiny",
        "--out",
        str(study),
        "--cache-dir",
        str(cache),
        "--arms",
        "random_pixel",  # given out of order: the study runs shuffled_pixel after the pso_pixel it replays
        "shuffled_pixel",
        "conventional",
        "pso_pixel",
    ]
    assert main(argv) == 0
    for arm in ("conventional", "pso_pixel", "shuffled_pixel", "random_pixel"):
        for seed in (0, 1):
            result = json.loads((study / "runs" / arm / f"seed{seed}" / "result.json").read_text())
            assert result["test"]["test/esa_score"] > 0
    assert json.loads((study / "runs" / "shuffled_pixel" / "seed0" / "result.json").read_text())["name"] == (
        "shuffled-swarm"
    )
    report = (study / "report.md").read_text()
    assert "Runs finished: 8 of 8." in report
    assert "| `pso_pixel` - `random_pixel` | ESA score | 2 |" in report
    assert "4 comparisons of the ESA score" in report and "Minimum detectable effect" in report
    assert "## The pre-registered comparison" in report and "Pairs run: 2" in report
    assert "Holm-adjusted p" in report and "no harm larger than" in report and "TOST" in report
    assert "## The swarm's slack beside the paper's Table 4" in report and "| ξ1 | +0.99, 7.21 |" in report
    assert "-29.1% orientation" in report  # the paper's own numbers beside ours
    summary = json.loads((study / "summary.json").read_text())
    assert {r["treatment"] for r in summary["paired"]} == {"pso_pixel", "random_pixel"}
    roles = {(r["treatment"], r["control"]): r["role"] for r in summary["paired"]}
    assert roles[("pso_pixel", "conventional")] == "primary" and roles[("pso_pixel", "shuffled_pixel")] == "secondary"
    assert roles[("random_pixel", "conventional")] == "exploratory"
    holm_rows = [r for r in summary["paired"] if "holm_p_value" in r]
    assert len(holm_rows) == 2 and all(r["holm_p_value"] >= r["t_p_value"] for r in holm_rows)
    # Resumes: nothing left to run, same numbers.
    assert main(argv) == 0
    assert json.loads((study / "summary.json").read_text())["paired"] == summary["paired"]


def test_the_swarms_slack_by_epoch_is_averaged_over_seeds():
    from pepso_lightning.study.mechanism import swarm_slack_by_epoch

    def run(shift):  # 3 epochs of 2 elements; SDs shrink as the swarm settles
        return {
            "epochs": [
                {
                    "epoch": e,
                    "pso/slack_mean/0": e + shift,
                    "pso/slack_mean/1": -e,
                    "pso/slack_std/0": 10.0 / (e + 1),
                    "pso/slack_std/1": 1.0,
                }
                for e in range(3)
            ]
        }

    slack = swarm_slack_by_epoch([run(0.0), run(2.0)])
    assert slack["runs"] == 2
    assert slack["first"] == {"epoch": 0, "mean": [1.0, 0.0], "std": [10.0, 1.0]}
    assert slack["middle"] == {"epoch": 1, "mean": [2.0, -1.0], "std": [5.0, 1.0]}
    assert slack["last"]["epoch"] == 2 and slack["last"]["mean"] == [3.0, -2.0]
    assert swarm_slack_by_epoch([{"epochs": [{"epoch": 0}]}]) == {}


def test_the_bounds_are_read_in_words():
    from pepso_lightning.study.mechanism import _allowed

    row = {"mean_control": 0.5, "lower": -0.01, "upper": 0.02}  # 2% improvement, 4% harm allowed
    assert _allowed(row) == "no improvement larger than 2.0% and no harm larger than 4.0% of the control's score"
    harm = {"mean_control": 0.5, "lower": 0.005, "upper": 0.02}  # the interval excludes any improvement
    assert _allowed(harm).startswith("no improvement at all (the lower bound is a harm of 1.0%)")
    gain = {"mean_control": 0.5, "lower": -0.02, "upper": -0.005}
    assert _allowed(gain).endswith("no harm at all (the upper bound is an improvement of 1.0%) of the control's score")


def test_the_mechanism_figure_draws_each_seed_across_the_arms(tmp_path, monkeypatch):
    import contextlib

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pepso_lightning.study import mechanism
    from pepso_lightning.study.mechanism import MechanismPreset, plot_arms

    preset = MechanismPreset("m", arms=("conventional", "pso_pixel", "shuffled_pixel"), seeds=(0, 1, 2))
    per_arm = {  # seed 2 has no pso_pixel run; shuffled_pixel has no runs at all
        "conventional": {0: {"test/esa_score": 1.0}, 1: {"test/esa_score": 2.0}, 2: {"test/esa_score": 3.0}},
        "pso_pixel": {0: {"test/esa_score": 0.5}, 1: {"test/esa_score": 2.5}},
    }
    drawn = {}

    @contextlib.contextmanager
    def capture(path, **kwargs):
        fig, ax = plt.subplots(**kwargs)
        drawn["ax"] = ax
        yield fig, ax
        fig.savefig(path)
        plt.close(fig)

    monkeypatch.setattr(mechanism, "figure", capture)
    assert plot_arms(preset, per_arm, tmp_path / "arms.png")
    ax = drawn["ax"]
    lines = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata())) for line in ax.get_lines()}
    # one line per seed, x = the arm's column among the arms that have runs, y = its test ESA score
    assert lines == {"seed 0": ([0, 1], [1.0, 0.5]), "seed 1": ([0, 1], [2.0, 2.5]), "seed 2": ([0], [3.0])}
    assert [t.get_text() for t in ax.get_xticklabels()] == ["conventional", "pso_pixel"]
    assert (tmp_path / "arms.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    monkeypatch.undo()
    assert plot_arms(preset, per_arm, tmp_path / "real.png") and (tmp_path / "real.png").stat().st_size > 1000
    assert not plot_arms(preset, {}, tmp_path / "none.png") and not (tmp_path / "none.png").exists()


def test_the_report_names_the_secondary_comparisons_that_did_not_run():
    from pepso_lightning.study.mechanism import _secondary_lines

    row = {
        "treatment": "pso_pixel",
        "control": "shuffled_pixel",
        "n": 3,
        "mean_difference": 0.01,
        "relative_change": 0.02,
        "ci_low": -0.01,
        "ci_high": 0.03,
        "t_p_value": 0.2,
        "holm_p_value": 0.2,
        "mean_control": 0.5,
        "lower": -0.005,
        "upper": 0.025,
        "mde": 0.02,
    }
    lines = "\n".join(_secondary_lines({"paired": [row]}))
    assert "Of the 5 named secondary comparisons, 1 had both arms in this study" in lines
    assert "not run here: `pso_pixel` - `random_pixel`, `pso_pixel` - `pso_pixel_unbound`" in lines
    assert "`pso_loss_weight` - `conventional` (`--arms` adds their arms). Holm adjusts over the 1 that ran." in lines
    assert "- `pso_pixel` - `shuffled_pixel` (3 pairs): 0.01 (+2.0%)" in lines
    assert "`pso_pixel` - `shuffled_pixel` (`--arms`" not in lines  # a comparison that ran is not listed as absent


def test_the_papers_single_runs_stand_beside_one_new_pairs_prediction_interval():
    from pepso_lightning.study.mechanism import single_run_lines

    def row(metric, label, control, low, high):
        return {
            "treatment": "pso_pixel",
            "control": "conventional",
            "metric": metric,
            "label": label,
            "n": 9,
            "mean_control": control,
            "prediction_low": low,
            "prediction_high": high,
        }

    paired = [
        # position: [-0.2, 0.3] m of 1.0 m is [-20%, +30%]: the paper's -13.1% is inside
        row("test/position_error_m", "position error (m)", 1.0, -0.2, 0.3),
        # orientation: [-2, 3] deg of 20 deg is [-10%, +15%]: the paper's -29.1% is outside
        row("test/orientation_error_deg", "orientation error (deg)", 20.0, -2.0, 3.0),
        {**row("test/position_error_m", "position error (m)", 1.0, -9.0, 9.0), "control": "shuffled_pixel"},
    ]
    lines = "\n".join(single_run_lines({"paired": paired}))
    assert (
        "- position error (m): the paper's -13.1% is inside our 95% prediction interval for one paired run, "
        "[-20.0%, +30.0%] (9 pairs)." in lines
    )
    assert (
        "- orientation error (deg): the paper's -29.1% is outside our 95% prediction interval for one paired "
        "run, [-10.0%, +15.0%] (9 pairs)." in lines
    )
    assert lines.count("- position error") == 1  # only the primary comparison's rows
    assert single_run_lines({"paired": []}) == []
    # an interval wholly below the paper's change: -29.1% lies above [-50%, -35%]
    below = [row("test/orientation_error_deg", "orientation error (deg)", 20.0, -10.0, -7.0)]
    assert "-29.1% is outside our 95% prediction interval for one paired run, [-50.0%, -35.0%]" in "\n".join(
        single_run_lines({"paired": below})
    )


def test_the_report_says_how_each_sign_flip_p_was_got():
    from pepso_lightning.study.mechanism import _p_method

    def summary(*sizes):
        return {"paired": [{"n": n} for n in sizes]}

    assert _p_method(summary(3, 8)) == "exact"  # 2^8 = 256 patterns, all counted
    sampled = _p_method(summary(23, 57))
    assert sampled.startswith("estimated from 100,000 random sign patterns") and "floor 1e-05" in sampled
    mixed = _p_method(summary(8, 23))
    assert mixed.startswith("exact up to 16 pairs; with more, estimated from 100,000 random sign patterns")
    # the boundary: 16 pairs are still counted exactly (2^16 = 65,536 patterns), as sign_flip_test does
    assert _p_method(summary(16)) == "exact"
    assert _p_method(summary(16, 17)).startswith("exact up to 16 pairs; with more")


def test_the_stated_sign_flip_method_is_the_one_the_test_uses():
    from pepso_lightning.study.stats import sign_flip_method, sign_flip_test

    # n equal differences: only all-plus and all-minus reach the observed sum, 2 of 2^n patterns.
    # Counted exactly at 16 pairs: 2 / 65,536. Sampled at 40 pairs: 100,000 draws meet neither (each
    # draw does with probability 2^-39), so the estimate is its floor, 1 / 100,001.
    assert sign_flip_test([1.0] * 16) == 2 / 2**16
    assert sign_flip_method(16) == "exact: all 65,536 sign patterns, the floor with 16 pairs 3.05e-05"
    assert sign_flip_test([1.0] * 40) == 1 / 100_001
    assert sign_flip_method(40).startswith("estimated from 100,000 random sign patterns")
    assert sign_flip_method(17).startswith("estimated from")  # the first size that is sampled
