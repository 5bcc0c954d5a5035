"""Zero-phase Butterworth low-pass filtering (the thesis's 6 Hz pre-filter, ch. 3).

The same computation as ``scipy.signal.butter(..., output="sos")`` followed by
``scipy.signal.sosfiltfilt`` (odd extension of ``3 * (2 * sections + 1)`` samples
at each end, the steady-state initial conditions of ``sosfilt_zi``, transposed
direct form II sections), written with numpy alone: importing ``scipy.signal``
costs a command about a second of start-up, many times the filtering itself. The
recursion runs over blocks of samples as matrix products (4 ms for 6000 samples of
4 signals), equal to scipy's sample-by-sample loop to rounding; the tests compare
every function with scipy's.
"""

from __future__ import annotations

import functools
import math

import numpy as np


def butterworth_lowpass_sos(order: int, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """Second-order sections of a digital Butterworth low-pass (bilinear transform).

    Parameters
    ----------
    order : int
        Filter order (number of poles), at least 1.
    cutoff_hz : float
        -3 dB frequency [Hz], below ``rate_hz / 2``.
    rate_hz : float
        Sampling rate [Hz].

    Returns
    -------
    numpy.ndarray, shape (ceil(order / 2), 6)
        Rows ``[b0, b1, b2, 1, a1, a2]``; the sections farthest from the unit
        circle first and the gain in the first one (scipy's ``zpk2sos`` order).
    """
    n = int(order)
    fs = 2.0                                      # frequencies normalised to Nyquist = 1
    warped = 2 * fs * math.tan(math.pi * (2.0 * cutoff_hz / rate_hz) / fs)
    analog = -np.exp(1j * np.pi * np.arange(-n + 1, n, 2) / (2 * n)) * warped
    k = warped ** n
    fs2 = 2 * fs
    poles = (fs2 + analog) / (fs2 - analog)       # bilinear transform of the poles
    k = k * np.real(1.0 / np.prod(fs2 - analog))  # the zeros all go to z = -1
    # scipy's zpk2sos pairing "nearest": the pole (pair) closest to the unit circle
    # first, with the zeros nearest to it; it becomes the last section. An odd
    # order pads a pole and a zero at 0; the real pole goes with the padded pole.
    groups = sorted([p for p in poles if p.imag > 0] + [p for p in poles if p.imag == 0],
                    key=lambda p: 1.0 - abs(p))
    zeros = [-1.0] * n + [0.0] * (n % 2)
    sections = []
    for p in groups:
        pair = []
        for _ in range(2):
            nearest = int(np.argmin([abs(z - p) for z in zeros]))
            pair.append(zeros.pop(nearest))
        b = [1.0, -(pair[0] + pair[1]), pair[0] * pair[1]]
        a = ([1.0, -2.0 * p.real, abs(p) ** 2] if p.imag > 0 else [1.0, -p.real, 0.0])
        sections.append(b + a)
    sos = np.array(sections[::-1], dtype=float)
    sos[0, :3] *= k
    return sos


def sosfilt_initial(sos: np.ndarray) -> np.ndarray:
    """Initial states of each section for the steady state of a unit step input.

    Returns
    -------
    numpy.ndarray, shape (sections, 2)
    """
    zi = np.empty((len(sos), 2))
    scale = 1.0
    for s, row in enumerate(sos):
        b, a = row[:3], row[3:]
        i_minus_a = np.eye(2) - np.array([[-a[1], -a[2]], [1.0, 0.0]]).T
        zi[s] = scale * np.linalg.solve(i_minus_a, b[1:] - a[1:] * b[0])
        scale *= b.sum() / a.sum()
    return zi


#: samples per block of :func:`sosfilt_columns`: long enough that the loop over blocks
#: costs little, short enough that the block matrices stay small (L x L)
BLOCK = 128


@functools.lru_cache(maxsize=64)  # the same sections filter forwards, backwards, every log
def _section_blocks(b0: float, b1: float, b2: float, a1: float, a2: float, length: int
                    ) -> tuple[np.ndarray, ...]:
    """Block form of one transposed direct form II section over ``length`` samples.

    The section is the state-space system z' = A z + B x, y = C z + D x with
    A = [[-a1, 1], [-a2, 0]], B = [b1 - a1 b0, b2 - a2 b0], C = [1, 0], D = b0.
    Over a block, y = O z + T x and z_end = A^L z + G x.
    """
    a = np.array([[-a1, 1.0], [-a2, 0.0]])
    b = np.array([b1 - a1 * b0, b2 - a2 * b0])
    powers = np.empty((length + 1, 2, 2))
    powers[0] = np.eye(2)
    for k in range(length):
        powers[k + 1] = a @ powers[k]
    observe = powers[:length, 0, :]                     # C A^j, (L, 2)
    impulse = np.concatenate([[b0], observe[:-1] @ b])  # h_0 = D, h_m = C A^(m-1) B
    idx = np.arange(length)
    lag = idx[:, None] - idx[None, :]
    toeplitz = np.where(lag >= 0, impulse[np.clip(lag, 0, None)], 0.0)
    gather = (powers[:length][::-1] @ b).T              # columns A^(L-1-i) B, (2, L)
    blocks = (observe, toeplitz, powers[length], gather)
    for arr in blocks:
        arr.setflags(write=False)       # cached and shared: no caller may change them
    return blocks


def sosfilt_columns(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """Filter the columns of ``x`` (n, k) through the sections from states ``zi``.

    ``zi`` has shape (sections, 2, k). The sections run one after the other, each
    over blocks of :data:`BLOCK` samples with matrix products (the recursion
    written per block), which equals the sample-by-sample recursion to rounding.
    """
    y = np.array(x, dtype=float)
    n = y.shape[0]
    for row, z0 in zip(sos, zi, strict=True):
        b0, b1, b2, _, a1, a2 = (float(v) for v in row)
        observe, toeplitz, a_block, gather = _section_blocks(b0, b1, b2, a1, a2, BLOCK)
        z = np.array(z0, dtype=float)
        for start in range(0, n, BLOCK):
            stop = min(start + BLOCK, n)
            m = stop - start
            seg = y[start:stop]
            out = observe[:m] @ z + toeplitz[:m, :m] @ seg
            if m == BLOCK:
                z = a_block @ z + gather @ seg
            y[start:stop] = out
    return y


def edge_padding(sos: np.ndarray) -> int:
    """Samples of odd extension at each end of a zero-phase filtering."""
    taps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * taps


def zero_phase_filter(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Run the sections forwards and backwards along axis 0 (zero phase).

    Parameters
    ----------
    sos : numpy.ndarray, shape (sections, 6)
    x : numpy.ndarray, shape (n,) or (n, k)
        Uniform samples, ``n`` greater than :func:`edge_padding`.

    Returns
    -------
    numpy.ndarray
        Same shape as ``x``; the amplitude response is the filter's squared.
    """
    x = np.asarray(x, dtype=float)
    columns = x.reshape(len(x), -1)
    edge = edge_padding(sos)
    zi = sosfilt_initial(sos)[:, :, None]
    ext = np.concatenate([2 * columns[:1] - columns[edge:0:-1], columns,
                          2 * columns[-1:] - columns[-2:-(edge + 2):-1]])
    y = sosfilt_columns(sos, ext, zi * ext[0])
    y = sosfilt_columns(sos, y[::-1], zi * y[-1])[::-1]
    out = y[edge:-edge]
    return out.reshape(x.shape)


def first_order_lowpass(x: np.ndarray, a: float) -> np.ndarray:
    """``y[n] = (1 - a) x[n] + a y[n - 1]`` from rest: the sampled filter 1/(1 + alpha s)
    with ``a = exp(-dt / alpha)``, as ``scipy.signal.lfilter([1 - a], [1, -a], x)``
    (equal to rounding)."""
    sos = np.array([[1.0 - a, 0.0, 0.0, 1.0, -a, 0.0]])
    return sosfilt_columns(sos, np.asarray(x, dtype=float)[:, None], np.zeros((1, 2, 1)))[:, 0]


def welch_density(x: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """Welch's power spectral density of ``x`` [unit^2/Hz] at frequencies [Hz]: periodic
    Hann windows of ``nperseg`` samples overlapping by half, each segment's mean
    removed, one-sided, averaged; as ``scipy.signal.welch(x, fs, nperseg=nperseg)``
    (equal to rounding; segments that do not fit at the end are left out, as there).
    """
    x = np.asarray(x, dtype=float)
    nperseg = min(int(nperseg), x.size)
    step = nperseg - nperseg // 2
    n_seg = (x.size - nperseg) // step + 1
    window = 0.5 - 0.5 * np.cos(2.0 * math.pi * np.arange(nperseg) / nperseg)
    segments = x[np.arange(n_seg)[:, None] * step + np.arange(nperseg)[None, :]]
    segments = segments - segments.mean(axis=1, keepdims=True)
    power = np.abs(np.fft.rfft(segments * window, axis=1)) ** 2
    power /= fs * float(np.dot(window, window))
    # one-sided: every frequency but zero (and the Nyquist one of an even length) twice
    power[:, 1:nperseg // 2 + 1 if nperseg % 2 else nperseg // 2] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs), power.mean(axis=0)
