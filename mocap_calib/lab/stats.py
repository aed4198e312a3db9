"""Significance tests of the paper's method comparison: one-way ANOVA and Tukey's HSD.

Paper section 2.4: every method is scored over five trials (mean, SD, min and max of the
validation wand-length error); the groups (one per method) are compared by a one-way
ANOVA and Tukey's HSD post-hoc test at p < 0.05 (the paper used SPSS 29; here
``scipy.stats.f_oneway`` and ``scipy.stats.tukey_hsd``, which compute the same
statistics: Fisher's F with (k - 1, N - k) degrees of freedom and the studentized range
of the group means with the pooled within-group variance, Tukey-Kramer for unequal
group sizes).

The wrappers return frozen result types with the sums of squares and degrees of freedom
spelled out, flag degenerate inputs (a constant value in every group, as the paper's
"Min" rows nearly are) instead of letting NaN through silently, and build the paper's
post-hoc notation ``(1) > (2) > (3) > (4)``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.stats

from mocap_calib.core.errors import ConfigError

__all__ = [
    'ALPHA',
    'format_p',
    'AnovaResult',
    'TukeyPair',
    'TukeyResult',
    'MeanSD',
    'mean_sd',
    'one_way_anova',
    'tukey_hsd',
    'posthoc_order',
]

Array = npt.NDArray[np.float64]


def format_p(p: float) -> str:
    """A p-value as a reader wants it: ``p < 0.001`` when it is that small (never
    ``p = 0.00``), else ``p = 0.004`` below 0.01 and ``p = 0.08`` above; ``p = n/a`` for NaN.
    """
    if math.isnan(p):
        return 'p = n/a'
    if p < 0.001:
        return 'p < 0.001'
    if p < 0.01:
        return f'p = {p:.3f}'
    return f'p = {p:.2f}'


ALPHA = 0.05
"""Significance level of the paper (section 2.4)."""


@dataclass(frozen=True, slots=True)
class MeanSD:
    """Mean and sample SD (ddof = 1) over trials: the ``a +- b`` cells of Table 3.

    Attributes:
        mean: mean over the trials.
        sd: sample standard deviation (ddof = 1; 0 for a single trial).
        n: number of trials.
    """

    mean: float
    sd: float
    n: int

    def format(self, digits: int = 2) -> str:
        """``'0.42 +- 0.09'`` with ``digits`` decimals."""
        return f'{self.mean:.{digits}f} +- {self.sd:.{digits}f}'

    def as_dict(self) -> dict[str, float | int]:
        """JSON-ready mapping."""
        return {'mean': self.mean, 'sd': self.sd, 'n': self.n}


def mean_sd(values: Sequence[float] | Array) -> MeanSD:
    """Mean and sample SD (ddof = 1) of the finite ``values``.

    Raises:
        ConfigError: no finite value.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ConfigError('mean_sd: no finite value')
    sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return MeanSD(float(v.mean()), sd, int(v.size))


def _groups(groups: Mapping[str, Sequence[float] | Array], what: str) -> dict[str, Array]:
    if len(groups) < 2:
        raise ConfigError(f'{what}: need >= 2 groups, got {len(groups)}')
    out: dict[str, Array] = {}
    for name, values in groups.items():
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.size < 2:
            raise ConfigError(f'{what}: group {name!r} has {v.size} value(s), need >= 2')
        if not np.all(np.isfinite(v)):
            raise ConfigError(f'{what}: group {name!r} has a non-finite value: {v.tolist()}')
        out[str(name)] = v
    return out


@dataclass(frozen=True, slots=True)
class AnovaResult:
    """One-way ANOVA of k groups, N values (Fisher; e.g. Montgomery, *Design and Analysis
    of Experiments*, section 3.3).

    Attributes:
        f: F statistic ``(SS_between / (k - 1)) / (SS_within / (N - k))``; NaN when
            degenerate.
        p: P(F(k - 1, N - k) >= f); NaN when degenerate.
        df_between, df_within: k - 1 and N - k.
        ss_between, ss_within: sums of squares between and within the groups.
        degenerate: no within-group variance (every group constant): F is undefined.
    """

    f: float
    p: float
    df_between: int
    df_within: int
    ss_between: float
    ss_within: float
    degenerate: bool

    def significant(self, alpha: float = ALPHA) -> bool:
        """True when ``p < alpha`` (False when degenerate)."""
        return bool(not self.degenerate and self.p < alpha)

    def format(self) -> str:
        """``'F = 31.98, p < 0.001'`` (the paper prints ``p = 0.00``; see :func:`format_p`),
        ``'F = n/a'`` when degenerate."""
        if self.degenerate:
            return 'F = n/a (no within-group variance)'
        return f'F = {self.f:.2f}, {format_p(self.p)}'

    def as_dict(self) -> dict[str, float | int | bool | None]:
        """JSON-ready mapping (NaN as None)."""
        return {
            'f': None if math.isnan(self.f) else self.f,
            'p': None if math.isnan(self.p) else self.p,
            'df_between': self.df_between,
            'df_within': self.df_within,
            'ss_between': self.ss_between,
            'ss_within': self.ss_within,
            'degenerate': self.degenerate,
        }


def one_way_anova(groups: Mapping[str, Sequence[float] | Array]) -> AnovaResult:
    """One-way ANOVA of the groups (``scipy.stats.f_oneway``; paper section 2.4).

    Args:
        groups: group name -> (n_i,) values, n_i >= 2, at least two groups.

    Returns:
        F, p, degrees of freedom and sums of squares.

    Raises:
        ConfigError: fewer than 2 groups, a group with fewer than 2 values or a
            non-finite value.
    """
    g = _groups(groups, 'ANOVA')
    values = list(g.values())
    allv = np.concatenate(values)
    grand = float(allv.mean())
    ss_b = float(sum(v.size * (float(v.mean()) - grand) ** 2 for v in values))
    ss_w = float(sum(float(np.sum((v - v.mean()) ** 2)) for v in values))
    k = len(values)
    n = int(allv.size)
    scale = max(float(np.max(np.abs(allv))), 1e-300)
    degenerate = ss_w <= 1e-24 * scale * scale * n
    if degenerate:
        f = p = math.nan
    else:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            res = scipy.stats.f_oneway(*values)
        f, p = float(res.statistic), float(res.pvalue)
    return AnovaResult(f, p, k - 1, n - k, ss_b, ss_w, degenerate)


@dataclass(frozen=True, slots=True)
class TukeyPair:
    """One pairwise comparison of Tukey's HSD.

    Attributes:
        a, b: group names.
        diff: ``mean(a) - mean(b)``.
        p: adjusted p-value (studentized range distribution).
        ci_low, ci_high: 95 % (1 - alpha) simultaneous confidence interval of ``diff``.
    """

    a: str
    b: str
    diff: float
    p: float
    ci_low: float
    ci_high: float

    def significant(self, alpha: float = ALPHA) -> bool:
        """True when ``p < alpha``."""
        return bool(self.p < alpha)

    def as_dict(self) -> dict[str, float | str]:
        """JSON-ready mapping."""
        return {
            'a': self.a,
            'b': self.b,
            'diff': self.diff,
            'p': self.p,
            'ci_low': self.ci_low,
            'ci_high': self.ci_high,
        }


@dataclass(frozen=True, slots=True)
class TukeyResult:
    """Tukey's HSD over k groups.

    Attributes:
        names: the groups, in input order.
        means: (k,) group means, in ``names`` order.
        pairs: one :class:`TukeyPair` per unordered pair (i < j in ``names`` order).
        alpha: level of the confidence intervals.
        degenerate: no within-group variance: p-values are 0 for different means and 1
            for equal ones, intervals are points.
    """

    names: tuple[str, ...]
    means: tuple[float, ...]
    pairs: tuple[TukeyPair, ...]
    alpha: float
    degenerate: bool

    def pair(self, a: str, b: str) -> TukeyPair:
        """The comparison of ``a`` and ``b`` (either order; ``diff`` is ``a - b``).

        Raises:
            ConfigError: an unknown group.
        """
        for p in self.pairs:
            if (p.a, p.b) == (a, b):
                return p
            if (p.a, p.b) == (b, a):
                return TukeyPair(a, b, -p.diff, p.p, -p.ci_high, -p.ci_low)
        raise ConfigError(f'Tukey HSD: no pair ({a!r}, {b!r}); groups are {list(self.names)}')

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        return {
            'names': list(self.names),
            'means': list(self.means),
            'alpha': self.alpha,
            'degenerate': self.degenerate,
            'pairs': [p.as_dict() for p in self.pairs],
        }


def tukey_hsd(
    groups: Mapping[str, Sequence[float] | Array], *, alpha: float = ALPHA
) -> TukeyResult:
    """Tukey's honestly significant difference test (``scipy.stats.tukey_hsd``).

    Args:
        groups: group name -> (n_i,) values, n_i >= 2, at least two groups.
        alpha: level of the simultaneous confidence intervals (paper: 0.05).

    Returns:
        Every pairwise difference with its adjusted p-value and interval.

    Raises:
        ConfigError: as :func:`one_way_anova`, or alpha outside (0, 1).
    """
    if not 0 < alpha < 1:
        raise ConfigError(f'Tukey HSD: alpha must be in (0, 1), got {alpha}')
    g = _groups(groups, 'Tukey HSD')
    names = tuple(g)
    values = list(g.values())
    means = tuple(float(v.mean()) for v in values)
    anova = one_way_anova(g)
    pairs = []
    if anova.degenerate:
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                d = means[i] - means[j]
                p = 1.0 if abs(d) <= 1e-12 * max(abs(means[i]), abs(means[j]), 1e-300) else 0.0
                pairs.append(TukeyPair(names[i], names[j], d, p, d, d))
        return TukeyResult(names, means, tuple(pairs), alpha, True)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        res = scipy.stats.tukey_hsd(*values)
        ci = res.confidence_interval(confidence_level=1.0 - alpha)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            pairs.append(
                TukeyPair(
                    names[i],
                    names[j],
                    float(res.statistic[i, j]),
                    float(res.pvalue[i, j]),
                    float(ci.low[i, j]),
                    float(ci.high[i, j]),
                )
            )
    return TukeyResult(names, means, tuple(pairs), alpha, False)


def posthoc_order(
    result: TukeyResult,
    *,
    labels: Mapping[str, str] | None = None,
    alpha: float = ALPHA,
) -> str:
    """The paper's post-hoc notation, e.g. ``'(1) > (2) > (3) > (4)'`` (Table 3).

    The groups are sorted by decreasing mean; consecutive groups are joined by ``' > '``
    when Tukey's HSD separates them (p < alpha) and by ``', '`` when it does not, so
    ``'(1), (2), (3), (4)'`` means no adjacent pair differs significantly (the paper's
    "Min" rows).

    Args:
        result: the Tukey test.
        labels: group name -> printed label (default: the name).
        alpha: significance level.
    """
    lab = dict(labels) if labels is not None else {}
    order = sorted(range(len(result.names)), key=lambda i: (-result.means[i], i))
    parts = [lab.get(result.names[order[0]], result.names[order[0]])]
    for prev, cur in zip(order[:-1], order[1:], strict=True):
        differ = result.pair(result.names[prev], result.names[cur]).significant(alpha)
        sep = ' > ' if differ else ', '
        parts.append(sep + lab.get(result.names[cur], result.names[cur]))
    return ''.join(parts)
