"""Resampling, zero-phase low-pass filter, preprocessing of a log, split."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from logtools import make_log_frame, write_log
from scipy import signal

from driveline_id.errors import InputError
from driveline_id.logs import read_log
from driveline_id.preprocess import Prepared, lowpass, preprocess, resample, split


@pytest.fixture
def log(tmp_path):
    return read_log(write_log(tmp_path / "trial.csv", make_log_frame(duration=30.0, seed=3)))


# --- resample ---------------------------------------------------------------------------
def test_resample_grid_and_linear_exactness():
    rng = np.random.default_rng(0)
    t = 2.5 + np.cumsum(rng.uniform(0.05, 0.11, 200))
    x = np.column_stack([3.0 * t - 1.0, -t])
    tu, xu = resample(t, x, 100.0)
    assert tu[0] == t[0]
    assert tu[-1] <= t[-1] < tu[-1] + 0.01
    np.testing.assert_allclose(np.diff(tu), 0.01, atol=1e-12)
    np.testing.assert_allclose(xu[:, 0], 3.0 * tu - 1.0, atol=1e-9)
    np.testing.assert_allclose(xu[:, 1], -tu, atol=1e-12)
    tu1, xu1 = resample(t, x[:, 0], 100.0)
    np.testing.assert_array_equal(xu1, xu[:, 0])


def test_resample_keeps_a_last_point_on_the_grid():
    t = np.array([0.0, 0.07, 0.15, 0.3])
    tu, _ = resample(t, t, 10.0)
    np.testing.assert_allclose(tu, [0.0, 0.1, 0.2, 0.3])


@pytest.mark.parametrize("t, x, rate, part", [
    ([0.0, 1.0], [1.0, 2.0], 0.0, "positive"),
    ([0.0, 1.0, 1.0], [1.0, 2.0, 3.0], 10.0, "strictly increasing"),
    ([0.0, 1.0], [1.0, 2.0, 3.0], 10.0, "shape"),
    ([0.0], [1.0], 10.0, "at least 2"),
])
def test_resample_errors(t, x, rate, part):
    with pytest.raises(InputError, match=part):
        resample(np.array(t), np.array(x), rate)


# --- lowpass ----------------------------------------------------------------------------
def _interior(n: int, rate: float, margin_s: float = 2.0) -> slice:
    m = int(margin_s * rate)
    return slice(m, n - m)


def test_lowpass_passes_1hz_without_delay():
    """1 Hz at a 1 kHz grid: amplitude error < 1 %, cross-correlation lag 0, phase < 1e-3 rad."""
    rate = 1000.0
    t = np.arange(0.0, 10.0, 1.0 / rate)
    x = np.sin(2 * np.pi * t)
    y = lowpass(x, rate, 6.0)
    m = _interior(t.size, rate)
    # least-squares fit y = a sin + b cos away from the ends
    basis = np.column_stack([np.sin(2 * np.pi * t[m]), np.cos(2 * np.pi * t[m])])
    (a, b), *_ = np.linalg.lstsq(basis, y[m], rcond=None)
    assert abs(np.hypot(a, b) - 1.0) < 0.01
    assert abs(np.arctan2(b, a)) < 1e-3
    lags = np.arange(-50, 51)  # +-50 ms
    xc = [np.dot(x[m], np.roll(y, -k)[m]) for k in lags]
    assert lags[int(np.argmax(xc))] == 0


def test_lowpass_attenuates_15hz_by_more_than_20db():
    rate = 100.0
    t = np.arange(0.0, 10.0, 1.0 / rate)
    x = np.sin(2 * np.pi * 15.0 * t)
    y = lowpass(x, rate, 6.0)
    m = _interior(t.size, rate)
    gain_db = 20 * np.log10(np.sqrt(np.mean(y[m] ** 2) / np.mean(x[m] ** 2)))
    assert gain_db < -20.0


def test_lowpass_filters_columns_independently():
    rate = 100.0
    t = np.arange(0.0, 5.0, 1.0 / rate)
    x = np.column_stack([np.sin(3 * t), np.cos(7 * t)])
    y = lowpass(x, rate)
    np.testing.assert_allclose(y[:, 1], lowpass(x[:, 1], rate), atol=1e-12)


@pytest.mark.parametrize("rate, cutoff, n, part", [
    (10.0, 5.0, 100, "Nyquist"),
    (10.0, 6.0, 100, "Nyquist"),
    (100.0, 0.0, 100, "positive"),
    (100.0, 6.0, 10, "too short"),
])
def test_lowpass_errors(rate, cutoff, n, part):
    with pytest.raises(InputError, match=part):
        lowpass(np.zeros(n), rate, cutoff)


# Property: resampled and filtered, a smooth signal stays close to the truth.
#
# Tolerance (a bound, not a fit): linear interpolation between samples h apart
# errs by at most h^2/8 max|x''| (standard interpolation bound), with
# max|x''| <= sum A_k w_k^2. The filter maps that error through its impulse
# response, so by at most ||g||_1 times as much (g = impulse response of the
# forward-backward filter, computed below), and it changes each true component
# by the factor |H(f_k)|^2, an error of at most sum A_k (1 - |H(f_k)|^2). Away
# from the ends (2 s, where the filter's edge padding no longer matters) the
# error must stay within the sum of the two, plus 1e-3 for the padding's decayed
# transient. With frequencies below 2 Hz and intervals up to 0.11 s this is at
# most ~0.26 per unit amplitude: the price of linear interpolation (thesis fig. 3.4).
RATE, CUTOFF = 100.0, 6.0
_IMPULSE = np.zeros(4001)
_IMPULSE[2000] = 1.0
FILTER_L1 = float(np.abs(lowpass(_IMPULSE, RATE, CUTOFF)).sum())
_SOS = signal.butter(4, CUTOFF, fs=RATE, output="sos")

components = st.lists(
    st.tuples(st.floats(0.05, 2.0), st.floats(0.1, 1.0), st.floats(0.0, 2 * np.pi)),
    min_size=1, max_size=3,
)


@settings(max_examples=40, deadline=None)
@given(comps=components,
       intervals=st.lists(st.floats(0.05, 0.11), min_size=120, max_size=200))
def test_resample_and_filter_track_a_smooth_signal(comps, intervals):
    def truth(t):
        return sum(a * np.sin(2 * np.pi * f * t + p) for f, a, p in comps)

    t = np.concatenate(([0.0], np.cumsum(intervals)))
    tu, xu = resample(t, truth(t), RATE)
    y = lowpass(xu, RATE, CUTOFF)
    m = (tu > tu[0] + 2.0) & (tu < tu[-1] - 2.0)
    h = float(np.max(intervals))
    interp_bound = h ** 2 / 8 * sum(a * (2 * np.pi * f) ** 2 for f, a, _ in comps)
    freqs = np.array([f for f, _, _ in comps])
    _, resp = signal.sosfreqz(_SOS, worN=freqs, fs=RATE)
    filter_bound = sum(a * (1 - abs(r) ** 2) for (_, a, _), r in zip(comps, resp, strict=True))
    tol = FILTER_L1 * interp_bound + filter_bound + 1e-3
    err = np.max(np.abs(y[m] - truth(tu[m])))
    assert err <= tol, f"error {err:.4f} > tolerance {tol:.4f}"


# --- preprocess ---------------------------------------------------------------------------
def test_preprocess_log(log):
    prep = preprocess(log)
    assert isinstance(prep, Prepared)
    assert prep.t[0] == log.time[0]
    assert prep.dt == pytest.approx(0.01)
    assert prep.y.shape == (prep.t.size, 3) and prep.u.shape == (prep.t.size,)
    assert prep.gear == log.gear and prep.source == log.path and prep.sha256 == log.sha256
    assert prep.filter_hz == 6.0 and prep.rate_hz == 100.0
    # speeds and u: the same interpolation and the same filter
    _, raw = resample(log.time, np.column_stack([log.wheel_speed, log.u]), 100.0)
    np.testing.assert_allclose(prep.y[:, 2], lowpass(raw[:, 0], 100.0), atol=1e-12)
    np.testing.assert_allclose(prep.u, lowpass(raw[:, 1], 100.0), atol=1e-9)


def test_same_filter_on_input_and_output_keeps_an_lti_relation():
    """y = G u on the grid  =>  filtered y = G (filtered u), away from the ends."""
    rate = 100.0
    rng = np.random.default_rng(5)
    u = np.cumsum(rng.normal(size=3000))
    b, a = signal.butter(2, 2.0, fs=rate)  # some LTI "driveline"
    y = signal.lfilter(b, a, u)
    lhs = lowpass(y, rate)
    rhs = signal.lfilter(b, a, lowpass(u, rate))
    m = _interior(u.size, rate, 5.0)
    assert np.max(np.abs(lhs[m] - rhs[m])) < 1e-6 * np.max(np.abs(y))


@pytest.mark.parametrize("filter_hz", [None, 0, 0.0])
def test_preprocess_without_filter(log, filter_hz):
    prep = preprocess(log, rate_hz=50.0, filter_hz=filter_hz)
    assert prep.filter_hz is None
    _, xu = resample(log.time, log.engine_speed, 50.0)
    np.testing.assert_array_equal(prep.y[:, 0], xu)


def test_preprocess_rejects_cutoff_at_nyquist(log):
    with pytest.raises(InputError, match="Nyquist"):
        preprocess(log, rate_hz=12.0, filter_hz=6.0)


# --- split and part -----------------------------------------------------------------------
def test_split_by_fraction_and_time(log):
    prep = preprocess(log)
    est, val = split(prep)
    assert len(est) + len(val) == len(prep)
    assert est.t[-1] < val.t[0]
    assert est.duration == pytest.approx(prep.duration / 2, abs=0.02)
    np.testing.assert_array_equal(np.concatenate([est.u, val.u]), prep.u)
    est, val = split(prep, split_time=20.0)
    assert est.t[-1] < 20.0 <= val.t[0] < 20.0 + prep.dt


@pytest.mark.parametrize("kwargs, part", [
    ({"fraction": 0.05}, "estimation part"),
    ({"fraction": 0.97}, "validation part"),
    ({"fraction": 1.0}, "between 0 and 1"),
    ({"split_time": 40.0}, "outside the data"),
    ({"split_time": 29.5}, "at least 2 s"),
])
def test_split_errors(log, kwargs, part):
    with pytest.raises(InputError, match=part):
        split(preprocess(log), **kwargs)


def test_part(log):
    prep = preprocess(log)
    p = prep.part(10.0, 12.0)
    assert p.t[0] == pytest.approx(10.0) and p.t[-1] == pytest.approx(12.0)
    assert len(p) == 201
    with pytest.raises(InputError, match="fewer than 2 samples"):
        prep.part(50.0, 60.0)
