"""The numpy Butterworth/zero-phase filter equals scipy.signal's butter + sosfiltfilt,
the first-order filter its lfilter and the spectrum its welch."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from driveline_id.filters import (
    butterworth_lowpass_sos,
    edge_padding,
    first_order_lowpass,
    sosfilt_initial,
    welch_density,
    zero_phase_filter,
)
from driveline_id.preprocess import lowpass


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 8])
@pytest.mark.parametrize("rate_hz,cutoff_hz", [(100, 6), (1000, 6), (250, 100), (2500, 1)])
def test_sections_equal_scipy_butter(order, rate_hz, cutoff_hz):
    ref = signal.butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    own = butterworth_lowpass_sos(order, cutoff_hz, rate_hz)
    np.testing.assert_allclose(own, ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(sosfilt_initial(ref), signal.sosfilt_zi(ref), rtol=1e-12)


@pytest.mark.parametrize("order,cutoff_hz", [(4, 6.0), (3, 20.0), (2, 1.0)])
def test_zero_phase_filter_equals_sosfiltfilt(order, cutoff_hz):
    rng = np.random.default_rng(order)
    x = rng.standard_normal((3000, 3)).cumsum(axis=0)
    sos = signal.butter(order, cutoff_hz, btype="low", fs=100, output="sos")
    np.testing.assert_allclose(zero_phase_filter(sos, x), signal.sosfiltfilt(sos, x, axis=0),
                               rtol=0, atol=1e-12 * np.abs(x).max())
    one = zero_phase_filter(sos, x[:, 0])
    assert one.shape == (3000,)
    np.testing.assert_allclose(one, signal.sosfiltfilt(sos, x[:, 0]), atol=1e-12 * 100)


def test_edge_padding_is_scipys_default():
    sos = signal.butter(4, 6, fs=100, output="sos")
    assert edge_padding(sos) == 15
    sos3 = signal.butter(3, 6, fs=100, output="sos")
    assert edge_padding(sos3) == 3 * (2 * 2 + 1 - 1)


def test_lowpass_keeps_a_slow_sine_and_removes_a_fast_one():
    t = np.arange(0, 20, 0.01)
    slow, fast = np.sin(2 * np.pi * 0.5 * t), 0.5 * np.sin(2 * np.pi * 20 * t)
    y = lowpass(slow + fast, 100.0, 6.0)
    inner = slice(200, -200)
    assert np.abs(y[inner] - slow[inner]).max() < 2e-3


@pytest.mark.parametrize("a", [0.3, 0.9, 0.999])
def test_first_order_lowpass_equals_lfilter(a):
    x = np.random.default_rng(3).standard_normal(3001).cumsum()
    want = signal.lfilter([1.0 - a], [1.0, -a], x)
    np.testing.assert_allclose(first_order_lowpass(x, a), want, rtol=1e-12,
                               atol=1e-12 * np.max(np.abs(want)))


@pytest.mark.parametrize("n, nperseg, fs", [(6000, 800, 100.0), (5993, 799, 100.0),
                                            (1000, 1000, 100.0), (50001, 20000, 2500.0),
                                            (37, 16, 10.0)])
def test_welch_density_equals_scipys_welch(n, nperseg, fs):
    rng = np.random.default_rng(n)
    x = rng.standard_normal(n) + 3.0 * np.sin(2 * np.pi * 1.3 * np.arange(n) / fs) + 0.5
    f_ref, p_ref = signal.welch(x, fs=fs, nperseg=nperseg)
    f, p = welch_density(x, fs, nperseg)
    np.testing.assert_allclose(f, f_ref, rtol=1e-14)
    np.testing.assert_allclose(p, p_ref, rtol=1e-10, atol=1e-12 * np.max(p_ref))
