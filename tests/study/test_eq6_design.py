"""The eq6 study's design (PE-PSO as the paper writes Eq. 6, on the PBR world): its comparisons' roles,
its Holm family, the record its report keeps, and its presets' arms and world."""

from __future__ import annotations

import dataclasses

import pytest

from pepso_lightning.study.mechanism import (
    EQ6_DESIGN,
    MECHANISM_DESIGN,
    get_mechanism_preset,
    mechanism_keys,
    record_lines,
)


def test_the_roles_are_the_named_ones_metric_by_metric():
    role = EQ6_DESIGN.role
    assert role("pso_input", "conventional_input", "test/esa_score") == "primary"
    assert role("pso_input", "conventional_input", "test_lightbox_like/esa_score") == "secondary"
    assert role("pso_input", "conventional_input", "test_sunlamp_like/esa_score") == "secondary"
    assert role("pso_input", "shuffled_input", "test/esa_score") == "secondary"
    assert role("pso_input", "shuffled_input", "test/position_error_m") == "secondary"  # the pair's role
    assert role("shuffled_input", "conventional_input", "test/esa_score") == "exploratory"  # not named
    family = [
        {"treatment": t, "control": c, "metric": m}
        for t, c, m in (
            ("pso_input", "shuffled_input", "test/esa_score"),
            ("pso_input", "shuffled_input", "test/position_error_m"),
            ("pso_input", "conventional_input", "test_lightbox_like/esa_score"),
            ("pso_input", "conventional_input", "test/esa_score"),
        )
    ]
    assert [EQ6_DESIGN.holm_family(r) for r in family] == [True, False, True, False]  # 3 in the family in all
    # The mechanism design keeps its roles by pair, as its report was made.
    assert MECHANISM_DESIGN.role("pso_pixel", "conventional", "test/position_error_m") == "primary"


def test_the_presets_run_the_design_on_the_pbr_world():
    pilot, tiny = get_mechanism_preset("eq6-pilot"), get_mechanism_preset("eq6-tiny")
    assert pilot.arms == ("conventional_input", "pso_input") and pilot.seeds == tuple(range(1000, 1008))
    assert tiny.arms == ("conventional_input", "pso_input", "shuffled_input")
    study = get_mechanism_preset("eq6")
    for preset in (pilot, tiny, study):
        assert "data.synthetic_renderer=pbr" in preset.base_overrides
        assert "data.synthetic_test_domains=[lightbox_like,sunlamp_like]" in preset.base_overrides
    assert tiny.design is EQ6_DESIGN and study.design is EQ6_DESIGN
    # The pilot ran before the study's file was written: the same comparisons, named in code only.
    assert pilot.design.preregistration == pilot.design.preregistration_commit == pilot.design.preregistration_utc == ""
    named_in_the_file = dict(
        preregistration=EQ6_DESIGN.preregistration,
        preregistration_commit=EQ6_DESIGN.preregistration_commit,
        preregistration_utc=EQ6_DESIGN.preregistration_utc,
    )
    assert dataclasses.replace(pilot.design, **named_in_the_file) == EQ6_DESIGN
    keys = [k for k, _ in mechanism_keys(pilot)]
    assert "test_lightbox_like/esa_score" in keys and "test_sunlamp_like/orientation_error_deg" in keys
    with pytest.raises(ValueError, match="must include 'conventional_input' \\(the control\\)"):
        pilot.replace(arms=("pso_input",))


def test_the_record_says_which_runs_came_after_the_pre_registration_and_from_committed_code():
    design = EQ6_DESIGN.__class__(
        **{**EQ6_DESIGN.__dict__, "preregistration_commit": "abc1234", "preregistration_utc": "2026-12-22T10:00:00"}
    )
    provenance = {
        "a/seed0": {"code": "pepso-lightning 0.1 at git commit abc1234", "finished_utc": "2026-12-22T11:00:00+00:00"},
        "a/seed1": {
            "code": "pepso-lightning 0.1 at git commit abc1234 with uncommitted changes to its sources",
            "finished_utc": "2026-12-22T12:00:00+00:00",
        },
        "b/seed0": {"code": "pepso-lightning 0.1 at git commit 0000000", "finished_utc": "2026-12-22T09:00:00+00:00"},
        "b/seed1": None,
    }
    text = "\n".join(record_lines(design, provenance, 2))
    assert "committed at abc1234 (2026-12-22T10:00:00)" in text
    assert "Of the 4 finished runs, 3 have a provenance record; 2 of them finished after that commit and 2 ran" in text
    assert "No report of partial results was committed while the study ran. This report holds 2 pairs." in text
    mechanism = "\n".join(record_lines(MECHANISM_DESIGN, {}, 57))
    assert "4 pairs (commit 2dedb31), 9 pairs (commit 4f1f181), 23 pairs (commit 4b85193), 35 pairs" in mechanism


@pytest.mark.slow
def test_the_tiny_eq6_study_runs_and_reports_every_domain(tmp_path, monkeypatch):
    from pepso_lightning.cli.study import main

    monkeypatch.setenv("PEPSO_CACHE", str(tmp_path / "cache"))
    assert main(["--preset", "eq6-tiny", "--out", str(tmp_path / "s")]) == 0
    report = (tmp_path / "s" / "report.md").read_text()
    assert "Holm-adjusted as one family of 3" in report and "ESA score, sunlamp_like" in report
    assert "`pso_input` - `conventional_input` (test_lightbox_like/esa_score) (2 pairs)" in report


def test_the_record_names_the_pairs_whose_arms_ran_on_different_machines():
    from pepso_lightning.study.invocation import machine_lines

    def record(kernel, load):
        return {"machine": f"AMD EPYC, 2 logical cores, no GPU, load average {load}; Linux {kernel}, Python 3.11.7"}

    # seed 0: both arms on kernel 6.18 (different loads: one machine); seed 1: the treatment on 7.3
    provenance = {
        "pso_input/seed0": record("6.18", "4.75 4.44 2.87"),
        "conventional_input/seed0": record("6.18", "1.62 1.00 0.50"),
        "pso_input/seed1": record("7.3", "2.00 2.00 2.00"),
        "conventional_input/seed1": record("6.18", "2.10 2.00 1.90"),
        "shuffled_input/seed1": record("7.3", "2.00 2.00 2.00"),
    }
    text = "\n".join(record_lines(EQ6_DESIGN, provenance, 2))
    assert "The runs ran on 2 machines" in text
    assert "Linux 6.18, Python 3.11.7: 3 runs" in text and "Linux 7.3, Python 3.11.7: 2 runs" in text
    pairs = "Of the 2 pairs of pso_input - conventional_input, 1 had its two arms made on different machines (seed 1)"
    assert pairs in text
    one_machine = {k: v for k, v in provenance.items() if k.endswith("seed0")}
    assert machine_lines(one_machine, ("pso_input", "conventional_input")) == []  # the load is not the machine
