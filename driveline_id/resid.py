"""Residual tests of a validation, like MATLAB's ``resid``.

On the residuals where the noise is: the one-step prediction errors of the model's
Kalman predictor at the logging instants (:mod:`driveline_id.innovations`), each divided
by its predicted standard deviation:

* **whiteness**: the Ljung-Box test of the normalised autocorrelation
  ``r_ee(k) = sum e(t) e(t-k) / sum e(t)^2`` at lags k = 1..L,
  ``Q = N (N + 2) sum r(k)^2 / (N - k)``, chi-square with L degrees of freedom;
* **independence**: the cross-correlation with the input prewhitened by an
  autoregressive model (Box and Jenkins), ``r_eu(k)`` for k = -L..L (positive
  k: the residual after the input, i.e. input effects the model missed;
  negative k: before it, e.g. feedback), each lag's sum normalised by its own
  variance (``Q = sum_k (sum_t e(t) a(t-k))^2 / sum_t e(t)^2 a(t-k)^2``, which is
  ``N sum r(k)^2`` for a residual of constant variance), chi-square with 2L + 1
  degrees of freedom.

A test fails when its p-value is below ``level`` (5 %): a model that explains
the data passes each at that rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .innovations import Readings
from .models import OUTPUT_NAMES

#: default number of lags of the residual tests
DEFAULT_LAGS = 25
#: default significance level of each residual test
DEFAULT_LEVEL = 0.05
#: two-sided 95 % quantile of the normal distribution (the bound drawn in the plots)
Z_95 = 1.96
#: highest order of the autoregressive model that prewhitens u
PREWHITEN_MAX_ORDER = 10


@dataclass
class CorrelationTest:
    """A portmanteau test of a residual's correlations.

    Attributes
    ----------
    kind
        ``autocorrelation`` (whiteness) or ``cross_correlation`` (independence of u).
    lags, values
        The lags tested and the normalised correlation at each.
    bound
        The 95 % bound ``1.96 / sqrt(N)`` of one correlation of a white residual
        (for the plots).
    n
        Samples the correlation was computed from.
    statistic, dof, p_value
        The portmanteau statistic, its chi-square degrees of freedom, its p-value.
    level
        Significance level: the test fails when ``p_value < level``.
    """

    kind: str
    lags: np.ndarray
    values: np.ndarray
    bound: float
    n: int
    statistic: float = float("nan")
    dof: int = 0
    p_value: float = float("nan")
    level: float = 0.05

    @property
    def outside(self) -> int:
        """Lags whose correlation lies outside the 95 % bound."""
        return int(np.sum(np.abs(self.values) > self.bound))

    @property
    def tested(self) -> int:
        return int(self.lags.size)

    @property
    def max_over_bound(self) -> float:
        """Largest |correlation| divided by the 95 % bound."""
        return float(np.max(np.abs(self.values)) / self.bound) if self.values.size else 0.0

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.p_value) and self.p_value >= self.level)

    @property
    def verdict(self) -> str:
        if self.n == 0:
            return "n/a"             # a speed the log lacks
        return "pass" if self.passed else "fail"

    def as_dict(self) -> dict:
        return {"verdict": self.verdict, "statistic": round(float(self.statistic), 3),
                "dof": int(self.dof), "p_value": float(f"{self.p_value:.4g}"),
                "samples": int(self.n), "lags_tested": self.tested,
                "outside_95_percent_bound": self.outside,
                "max_over_bound": round(self.max_over_bound, 3)}


def autocorrelation(e: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation ``r(k), k = 0..max_lag`` of ``e`` (mean removed); r(0) = 1."""
    e = np.asarray(e, dtype=float) - np.mean(e)
    n = e.size
    den = float(np.dot(e, e))
    if den <= 0:
        return np.zeros(max_lag + 1)
    return np.array([np.dot(e[k:], e[:n - k]) / den for k in range(max_lag + 1)])


def cross_correlation(e: np.ndarray, u: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised ``r_eu(k) = sum e(t) u(t-k) / sqrt(sum e^2 sum u^2)``, k = -max_lag..max_lag."""
    e = np.asarray(e, dtype=float) - np.mean(e)
    u = np.asarray(u, dtype=float) - np.mean(u)
    den = math.sqrt(float(np.dot(e, e)) * float(np.dot(u, u)))
    out = np.zeros(2 * max_lag + 1)
    if den <= 0:
        return out
    for j, k in enumerate(range(-max_lag, max_lag + 1)):
        out[j] = np.dot(*_lag_pairs(e, u, k)) / den
    return out


def _lag_pairs(e: np.ndarray, u: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The overlapping parts ``e(t)``, ``u(t - k)`` of two equally long series."""
    n = e.size
    return (e[k:], u[:n - k]) if k >= 0 else (e[:n + k], u[-k:])


def prewhiten(u: np.ndarray, max_order: int = PREWHITEN_MAX_ORDER) -> np.ndarray:
    """The innovations of an autoregressive model of ``u`` (Yule-Walker, order by AIC up
    to ``max_order``): ``u`` made white, so that its cross-correlations with a white
    residual are independent across lags (Box and Jenkins' prewhitening)."""
    u = np.asarray(u, dtype=float) - np.mean(u)
    n = u.size
    r = autocorrelation(u, max_order) if n > max_order + 2 else np.zeros(1)
    best, best_aic = np.zeros(0), math.inf
    for order in range(0, min(max_order, n // 4) + 1):
        if order == 0:
            a, s2 = np.zeros(0), 1.0
        else:
            R = np.array([[r[abs(i - j)] for j in range(order)] for i in range(order)])
            try:
                a = np.linalg.solve(R, r[1:order + 1])
            except np.linalg.LinAlgError:
                break
            s2 = 1.0 - float(np.dot(a, r[1:order + 1]))
            if s2 <= 1e-12:
                break
        aic = n * math.log(s2) + 2 * order
        if aic < best_aic:
            best, best_aic = a, aic
    out = u.copy()
    for k, ak in enumerate(best, start=1):
        out[k:] -= ak * u[:-k]
    return out[len(best):] if len(best) else out


def whiteness_test(e: np.ndarray, lags: int, level: float = DEFAULT_LEVEL) -> CorrelationTest:
    """Ljung-Box test of ``e`` at lags 1..``lags``:
    ``Q = N (N + 2) sum_k r(k)^2 / (N - k)``, chi-square with ``lags`` degrees of freedom
    for a white residual."""
    e = np.asarray(e, dtype=float)
    n = e.size
    r = autocorrelation(e, lags)[1:]
    k = np.arange(1, lags + 1)
    q = float(n * (n + 2) * np.sum(r * r / (n - k)))
    return CorrelationTest("autocorrelation", k, r, Z_95 / math.sqrt(n), n, q, lags,
                           float(_chi2_sf(q, lags)), level)


def independence_test(e: np.ndarray, u: np.ndarray, lags: int,
                      level: float = DEFAULT_LEVEL) -> CorrelationTest:
    """Cross-correlation test of ``e`` with the prewhitened input ``a`` (:func:`prewhiten`)
    at lags -``lags``..``lags``, in its heteroscedasticity-consistent form:
    ``Q = sum_k (sum_t e(t) a(t-k))^2 / sum_t e(t)^2 a(t-k)^2``, chi-square with
    ``2 lags + 1`` degrees of freedom for a residual independent of u.

    For a residual of constant variance this is ``N sum_k r(k)^2``; unlike that form it
    holds its level when the residual's variance follows the input: a reading's
    prediction error is larger where the torque steps between logging instants (the
    torque there is only guessed). On 60 clean simulated logs the true parameters passed
    166 of 180 tests with ``N sum r^2`` (92.2 %) and 171 of 180 with this form (95.0 %;
    nominal 95 %). ``values`` are the normalised cross-correlations r(k)
    (:func:`cross_correlation`) for the plot."""
    e = np.asarray(e, dtype=float)
    a = prewhiten(u)
    e = e[e.size - a.size:]
    n = e.size
    r = cross_correlation(e, a, lags)
    ec, ac = e - np.mean(e), a - np.mean(a)
    q = 0.0
    for k in range(-lags, lags + 1):
        x, y = _lag_pairs(ec, ac, k)
        v = float(np.dot(x * x, y * y))
        if v > 0:
            q += float(np.dot(x, y)) ** 2 / v
    dof = 2 * lags + 1
    return CorrelationTest("cross_correlation", np.arange(-lags, lags + 1), r,
                           Z_95 / math.sqrt(n), n, q, dof, float(_chi2_sf(q, dof)), level)


def _chi2_sf(q: float, dof: int) -> float:
    """P(chi^2_dof > q): ``scipy.stats.chi2.sf``'s own function, without importing
    scipy.stats (1 s)."""
    from scipy.special import chdtrc

    return float(chdtrc(dof, max(q, 0.0)))


@dataclass
class ChannelTests:
    """Whiteness and independence of one channel's residual."""

    whiteness: CorrelationTest
    independence: CorrelationTest

    def verdicts(self) -> dict[str, str]:
        return {"whiteness": self.whiteness.verdict, "independence": self.independence.verdict}


def residual_tests(readings: Readings, *, lags: int = DEFAULT_LAGS,
                   level: float = DEFAULT_LEVEL) -> tuple[dict[str, ChannelTests], int]:
    """Residual tests of each speed on the one-step prediction errors at the logging
    instants (:func:`driveline_id.innovations.predict_readings`), each divided by its
    predicted standard deviation.

    Parameters
    ----------
    readings
        The model's predicted readings.
    lags
        Largest lag tested, in readings of the channel; capped at a quarter of them.
    level
        Significance level of each test.

    Returns
    -------
    tests, lags_used
    """
    series = [readings.channel(c) for c in range(3)]
    # a speed the log lacks has no readings and no tests
    n_min = min((len(e) for _, e, _ in series if len(e)), default=0)
    if n_min < 20:
        raise InputError(f"only {n_min} logged readings of a speed to test; validate on "
                         f"longer data")
    lags_used = max(1, min(int(lags), n_min // 4))
    none = np.zeros(0)
    tests = {name: (ChannelTests(whiteness_test(e, lags_used, level),
                                 independence_test(e, u, lags_used, level)) if len(e) else
                    ChannelTests(CorrelationTest("autocorrelation", none, none, math.nan, 0),
                                 CorrelationTest("cross_correlation", none, none, math.nan, 0)))
             for name, (_, e, u) in zip(OUTPUT_NAMES, series, strict=True)}
    return tests, lags_used
