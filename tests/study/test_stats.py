import math

import pytest

from pepso_lightning.study.stats import paired_summary, sign_flip_test, t_cdf, t_quantile


@pytest.mark.parametrize(
    "df, expected",
    [(1, 12.706204736), (2, 4.302652730), (3, 3.182446305), (5, 2.570581836), (10, 2.228138852), (30, 2.042272456)],
)
def test_t_quantile_matches_tables(df, expected):
    assert t_quantile(0.975, df) == pytest.approx(expected, abs=1e-7)


def test_t_quantile_other_levels_and_symmetry():
    assert t_quantile(0.95, 4) == pytest.approx(2.131846786, abs=1e-7)
    assert t_quantile(0.025, 10) == pytest.approx(-t_quantile(0.975, 10))
    assert t_quantile(0.5, 7) == pytest.approx(0.0, abs=1e-9)
    # Cauchy (df = 1) has a closed form: F(x) = 1/2 + atan(x)/pi
    for x in (-3.0, 0.4, 2.0, 50.0):
        assert t_cdf(x, 1) == pytest.approx(0.5 + math.atan(x) / math.pi, abs=1e-9)


def test_t_arguments_checked():
    with pytest.raises(ValueError, match="p must be in"):
        t_quantile(1.0, 3)
    with pytest.raises(ValueError, match="df must be"):
        t_cdf(1.0, 0)


def test_sign_flip_hand_computed():
    assert sign_flip_test([1.0, 2.0, 3.0]) == 0.25  # 2 of 8 patterns reach |sum| = 6
    assert sign_flip_test([1.0, -1.0]) == 1.0  # observed sum 0: every pattern reaches it
    # observed 1 - 2 + 4 = 3; the 8 patterns give +-7, +-5, +-3, +-1: |sum| >= 3 for 6 of 8
    assert sign_flip_test([1.0, -2.0, 4.0]) == 0.75
    assert sign_flip_test([3.0, 3.0, 3.0, 3.0]) == 2 / 16
    assert sign_flip_test([0.0, 0.0]) == 1.0


def test_sign_flip_monte_carlo_is_seeded_and_close_to_exact():
    diffs = [0.3, -0.1, 0.5, 0.2, 0.4, -0.2, 0.6, 0.1, 0.3, 0.2, -0.05, 0.45, 0.25, 0.15, 0.35, 0.05, 0.5, -0.1]
    exact = sign_flip_test(diffs, exact_max_n=20)
    approx = sign_flip_test(diffs, exact_max_n=16, samples=20000, seed=1)
    assert approx == sign_flip_test(diffs, exact_max_n=16, samples=20000, seed=1)
    assert approx == pytest.approx(exact, abs=0.01)
    with pytest.raises(ValueError, match="empty"):
        sign_flip_test([])


def test_paired_summary_hand_computed():
    s = paired_summary([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])  # differences 1, 2, 3: mean 2, sd 1
    half = 4.302652730 / math.sqrt(3)
    assert s.n == 3 and s.mean_difference == 2.0
    assert s.ci_low == pytest.approx(2 - half, abs=1e-7) and s.ci_high == pytest.approx(2 + half, abs=1e-7)
    assert s.p_value == 0.25 and s.mean_control == 2.0 and s.mean_treatment == 4.0
    assert s.relative_change == pytest.approx(1.0)
    one = paired_summary([1.0], [0.5])
    assert math.isnan(one.ci_low) and one.p_value == 1.0 and one.mean_difference == -0.5
    with pytest.raises(ValueError, match="pair up"):
        paired_summary([1.0, 2.0], [1.0])
