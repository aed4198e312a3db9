"""ANOVA and Tukey HSD wrappers against hand-computed and textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from mocap_calib.core.errors import ConfigError
from mocap_calib.lab.stats import format_p, mean_sd, one_way_anova, posthoc_order, tukey_hsd

# Three groups of three, by hand: means 2, 5, 8, grand mean 5;
# SS_between = 3 * (9 + 0 + 9) = 54 (df 2, MS 27), SS_within = 3 * 2 = 6 (df 6, MS 1);
# F = 27; for F(2, n) the tail is closed form, p = (1 + 2 F / n)^(-n / 2) = 10^-3.
ABC = {'A': [1.0, 2.0, 3.0], 'B': [4.0, 5.0, 6.0], 'C': [7.0, 8.0, 9.0]}


def test_anova_by_hand() -> None:
    r = one_way_anova(ABC)
    assert (r.df_between, r.df_within) == (2, 6)
    assert r.ss_between == pytest.approx(54.0)
    assert r.ss_within == pytest.approx(6.0)
    assert r.f == pytest.approx(27.0)
    assert r.p == pytest.approx(1e-3, rel=1e-9)
    assert r.significant() and not r.degenerate
    assert r.format() == f'F = 27.00, {format_p(r.p)}'  # p at 0.001, to rounding


@pytest.mark.parametrize(
    ('p', 'text'),
    [(2e-9, 'p < 0.001'), (0.0042, 'p = 0.004'), (0.0812, 'p = 0.08'), (math.nan, 'p = n/a')],
)
def test_p_values_are_never_printed_as_zero(p: float, text: str) -> None:
    assert format_p(p) == text


def test_anova_unequal_sizes_is_the_pooled_t_test() -> None:
    # A: mean 2.5, SS 5; B: mean 4, SS 8; grand mean 22/7;
    # SS_between = 4 (2.5 - 22/7)^2 + 3 (4 - 22/7)^2 = 27/7; F = (27/7) / (13/5) = 135/91.
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0]
    r = one_way_anova({'a': a, 'b': b})
    assert r.ss_between == pytest.approx(27.0 / 7.0)
    assert r.ss_within == pytest.approx(13.0)
    assert r.f == pytest.approx(135.0 / 91.0)
    # two groups: F = t^2 and the same p as Student's pooled two-sided t-test
    t = scipy.stats.ttest_ind(a, b, equal_var=True)
    assert r.f == pytest.approx(float(t.statistic) ** 2)
    assert r.p == pytest.approx(float(t.pvalue))
    assert not r.significant()


def test_tukey_against_the_studentized_range_table() -> None:
    r = tukey_hsd(ABC)
    ab = r.pair('A', 'B')
    assert ab.diff == pytest.approx(-3.0)
    # q = |diff| / sqrt(MS_within / n) = 3 / sqrt(1/3) = 5.196; textbook critical values
    # q_0.05(3, 6) = 4.34 and q_0.01(3, 6) = 6.33: 0.01 < p < 0.05.
    assert 0.01 < ab.p < 0.05
    assert ab.p == pytest.approx(float(scipy.stats.studentized_range.sf(3 * math.sqrt(3), 3, 6)))
    # 95 % interval: diff +- q_0.05(3, 6) sqrt(1/3) = -3 +- 4.339 * 0.5774 = -3 +- 2.505
    assert ab.ci_low == pytest.approx(-3.0 - 2.505, abs=0.01)
    assert ab.ci_high == pytest.approx(-3.0 + 2.505, abs=0.01)
    ac = r.pair('A', 'C')
    assert ac.p < 0.01 and ac.significant()
    # either order; the difference changes sign
    ca = r.pair('C', 'A')
    assert ca.diff == pytest.approx(6.0) and ca.p == ac.p
    assert ca.ci_low == pytest.approx(-ac.ci_high)
    assert r.means == pytest.approx((2.0, 5.0, 8.0))


def test_posthoc_order_notation() -> None:
    labels = {'A': '(1)', 'B': '(2)', 'C': '(3)'}
    assert posthoc_order(tukey_hsd(ABC), labels=labels) == '(3) > (2) > (1)'
    close = {'A': [1.0, 2.0, 3.0], 'B': [1.5, 2.5, 3.5], 'C': [10.0, 11.0, 12.0]}
    assert posthoc_order(tukey_hsd(close)) == 'C > B, A'
    # nothing separates (means 2, 2.033, 2.067): the paper's "(1), (2), (3), (4)"
    noise = {'x': [1.0, 2.0, 3.0], 'y': [1.1, 2.1, 2.9], 'z': [0.9, 2.2, 3.1]}
    assert posthoc_order(tukey_hsd(noise), labels={'x': '(1)', 'y': '(2)', 'z': '(3)'}) == (
        '(3), (2), (1)'
    )


def test_degenerate_groups_are_flagged_not_nan_silently() -> None:
    r = one_way_anova({'a': [0.0, 0.0], 'b': [0.0, 0.0], 'c': [1.0, 1.0]})
    assert r.degenerate and math.isnan(r.f) and math.isnan(r.p)
    assert not r.significant()
    assert 'n/a' in r.format()
    assert r.as_dict()['f'] is None
    t = tukey_hsd({'a': [0.0, 0.0], 'b': [0.0, 0.0], 'c': [1.0, 1.0]})
    assert t.degenerate
    assert t.pair('a', 'b').p == 1.0 and t.pair('a', 'c').p == 0.0


@pytest.mark.parametrize(
    ('groups', 'match'),
    [
        ({'a': [1.0, 2.0]}, 'need >= 2 groups'),
        ({'a': [1.0, 2.0], 'b': [1.0]}, "group 'b' has 1 value"),
        ({'a': [1.0, 2.0], 'b': [1.0, float('nan')]}, "group 'b' has a non-finite value"),
    ],
)
def test_bad_groups(groups: dict[str, list[float]], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        one_way_anova(groups)
    with pytest.raises(ConfigError, match=match):
        tukey_hsd(groups)


def test_tukey_alpha_and_unknown_pair() -> None:
    with pytest.raises(ConfigError, match='alpha'):
        tukey_hsd(ABC, alpha=1.5)
    with pytest.raises(ConfigError, match="no pair \\('A', 'Z'\\)"):
        tukey_hsd(ABC).pair('A', 'Z')


def test_mean_sd_is_the_sample_sd() -> None:
    m = mean_sd([1.0, 2.0, 3.0, float('nan')])
    assert (m.mean, m.sd, m.n) == (2.0, 1.0, 3)
    assert m.format() == '2.00 +- 1.00'
    assert mean_sd(np.array([0.5])).sd == 0.0
    with pytest.raises(ConfigError, match='no finite value'):
        mean_sd([float('nan')])
