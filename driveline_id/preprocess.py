"""Preprocessing: resample a log onto a uniform grid, low-pass filter, split.

Thesis section 3.2: the logs are not equidistant in time (0.05-0.11 s), so they
are resampled by linear interpolation; interpolation adds frequencies above
those in the data, so the result is low-pass filtered at 6 Hz (about half the
original sampling rate), offline and without phase shift. Here the filter is a
Butterworth low-pass run forwards and backwards (:mod:`driveline_id.filters`, the
computation of ``scipy.signal.sosfiltfilt``),
whose response is ``|H(f)|^2``: real, so zero phase. Speeds and the input u are
filtered with the same filter, so that a linear time-invariant relation between
u and the speeds holds exactly for the filtered signals too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .filters import butterworth_lowpass_sos, edge_padding, zero_phase_filter
from .logs import SPEEDS, Log
from .models.components import COG_DELAY_MAX, cog_interval
from .rates import TRUCK_FILTER_HZ, TRUCK_RATE_HZ

#: shortest estimation or validation part accepted by :func:`split` [s]
MIN_PART_SECONDS = 2.0
#: names of the columns of :attr:`Prepared.y`
OUTPUTS = SPEEDS


def resample(t: np.ndarray, x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of samples ``(t, x)`` onto a uniform grid.

    Parameters
    ----------
    t : numpy.ndarray, shape (n,)
        Sample times [s], strictly increasing, spacing may vary.
    x : numpy.ndarray, shape (n,) or (n, k)
        Samples; several signals in columns.
    rate_hz : float
        Rate of the uniform grid [Hz].

    Returns
    -------
    t_uniform : numpy.ndarray, shape (m,)
        ``t[0] + j / rate_hz`` for ``j = 0 .. m-1``, the last point not after ``t[-1]``.
    x_uniform : numpy.ndarray, shape (m,) or (m, k)
        ``x`` linearly interpolated at ``t_uniform``.

    Raises
    ------
    InputError
        If the rate is not positive, the times are not strictly increasing, or
        the shapes disagree.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise InputError(f"resampling rate must be positive, got {rate_hz} Hz")
    if t.ndim != 1 or t.size < 2:
        raise InputError("resampling needs at least 2 samples")
    if x.shape[0] != t.size or x.ndim > 2:
        raise InputError(f"resampling: {t.size} time stamps but samples of shape {x.shape}")
    if not np.all(np.diff(t) > 0):
        raise InputError("resampling: time stamps must be strictly increasing")
    # small slack so a grid point that lands on t[-1] up to rounding is kept
    m = int(np.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1
    tu = t[0] + np.arange(m) / rate_hz  # multiply, not accumulate, to avoid drift
    if x.ndim == 1:
        return tu, np.interp(tu, t, x)
    return tu, np.column_stack([np.interp(tu, t, x[:, j]) for j in range(x.shape[1])])


def _sos(rate_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    nyquist = rate_hz / 2.0
    if not np.isfinite(cutoff_hz) or cutoff_hz <= 0:
        raise InputError(f"filter cutoff must be positive, got {cutoff_hz} Hz")
    if cutoff_hz >= nyquist:
        raise InputError(
            f"filter cutoff {cutoff_hz:g} Hz is at or above the Nyquist frequency "
            f"{nyquist:g} Hz of the {rate_hz:g} Hz grid; lower the cutoff or raise the rate"
        )
    if int(order) != order or order < 1:
        raise InputError(f"filter order must be a positive whole number, got {order}")
    return butterworth_lowpass_sos(int(order), cutoff_hz, rate_hz)


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float = TRUCK_FILTER_HZ, order: int = 4
            ) -> np.ndarray:
    """Zero-phase Butterworth low-pass filter along axis 0.

    The filter runs forwards and backwards (as ``scipy.signal.sosfiltfilt``), so
    the amplitude response is that of the Butterworth filter squared (-6 dB at
    the cutoff, effective order ``2 * order``) and the phase is zero.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,) or (n, k)
        Uniformly sampled signal(s).
    rate_hz : float
        Sampling rate of ``x`` [Hz].
    cutoff_hz : float
        Cutoff frequency [Hz], below the Nyquist frequency ``rate_hz / 2``.
    order : int
        Butterworth order of one pass.

    Returns
    -------
    numpy.ndarray
        Filtered signal, same shape as ``x``.

    Raises
    ------
    InputError
        If the cutoff is not below Nyquist or the signal is too short to filter.
    """
    sos = _sos(rate_hz, cutoff_hz, order)
    x = np.asarray(x, dtype=float)
    # the odd extension at each end; the signal must be longer than it
    padlen = edge_padding(sos)
    if x.shape[0] <= padlen:
        raise InputError(
            f"signal of {x.shape[0]} samples is too short to filter (needs more than {padlen})"
        )
    return zero_phase_filter(sos, x)


@dataclass(eq=False)
class RawSamples:
    """A log's samples as logged: the speeds at their own time stamps, u at the rows'.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Logging instants [s].
    y : numpy.ndarray, shape (n, 3)
        Engine, transmission and wheel speed readings [rad/s].
    u : numpy.ndarray, shape (n,)
        Input u = M_m - M_fr:m [Nm].
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    def between(self, t0: float, t1: float) -> RawSamples:
        """The samples logged at ``t0 <= t <= t1`` [s]."""
        keep = (self.t >= t0) & (self.t <= t1)
        return RawSamples(self.t[keep], self.y[keep], self.u[keep])


@dataclass(eq=False)
class Prepared:
    """A log resampled onto a uniform grid and filtered: ready to fit.

    Attributes
    ----------
    t : numpy.ndarray, shape (N,)
        Uniform grid [s], starting at the log's first time stamp.
    y : numpy.ndarray, shape (N, 3)
        Engine, transmission and wheel speed [rad/s], filtered.
    u : numpy.ndarray, shape (N,)
        Input u = M_m - M_fr:m [Nm], filtered the same way.
    rate_hz : float
        Grid rate [Hz].
    filter_hz : float or None
        Low-pass cutoff [Hz]; None if not filtered.
    gear : int
        Engaged gear.
    source : str
        The log file.
    sha256 : str
        SHA-256 of the log file.
    raw : RawSamples or None
        The whole log as logged (every part keeps the whole log, so that it can be
        prepared again with other sensor timing, :meth:`reshifted`).
    cog_shift : dict or None
        Cogs per revolution the speed samples were moved back with before the
        resampling (:func:`cog_shifted_times`), per speed; None: stamps as logged.
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    rate_hz: float
    filter_hz: float | None
    gear: int
    source: str
    sha256: str
    raw: RawSamples | None = None
    cog_shift: dict[str, float] | None = None

    @property
    def dt(self) -> float:
        """Grid interval [s]."""
        return 1.0 / self.rate_hz

    @property
    def duration(self) -> float:
        """Time from the first to the last grid point [s]."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def __len__(self) -> int:
        return int(self.t.size)

    def part(self, t0: float, t1: float) -> Prepared:
        """The samples with ``t0 <= t <= t1`` [s] (up to rounding of the grid).

        Raises
        ------
        InputError
            If fewer than 2 samples lie in the interval.
        """
        eps = 1e-9 * self.dt
        keep = (self.t >= t0 - eps) & (self.t <= t1 + eps)
        if keep.sum() < 2:
            raise InputError(
                f"{self.source}: the part {t0:g}-{t1:g} s holds fewer than 2 samples "
                f"(the data covers {self.t[0]:g}-{self.t[-1]:g} s)"
            )
        return self._take(keep)

    def raw_part(self) -> RawSamples | None:
        """The logged samples within this part's time range (None without raw samples)."""
        if self.raw is None or not self.t.size:
            return None
        return self.raw.between(float(self.t[0]), float(self.t[-1]))

    def reshifted(self, cogs: dict[str, float] | None) -> Prepared:
        """This part prepared again from the whole log with the speed samples moved
        back by the cog intervals of ``cogs`` (:func:`prepare_grid`).

        Raises
        ------
        InputError
            Without the raw samples.
        """
        if self.raw is None:
            raise InputError(f"{self.source}: the logged samples are not at hand to prepare "
                             f"the data again")
        t, y, u = prepare_grid(self.raw, self.rate_hz, self.filter_hz, cogs, self.source)
        i0 = int(round((self.t[0] - t[0]) * self.rate_hz))
        idx = slice(i0, i0 + len(self.t))
        return Prepared(t=self.t.copy(), y=np.ascontiguousarray(y[idx]),
                        u=np.ascontiguousarray(u[idx]), rate_hz=self.rate_hz,
                        filter_hz=self.filter_hz, gear=self.gear, source=self.source,
                        sha256=self.sha256, raw=self.raw,
                        cog_shift=dict(cogs) if cogs else None)

    def _take(self, index: np.ndarray | slice) -> Prepared:
        return Prepared(t=self.t[index].copy(), y=self.y[index].copy(), u=self.u[index].copy(),
                        rate_hz=self.rate_hz, filter_hz=self.filter_hz, gear=self.gear,
                        source=self.source, sha256=self.sha256, raw=self.raw,
                        cog_shift=self.cog_shift)


#: longest cog-sensor delay corrected [s], the reading model's (near standstill the last
#: complete cog interval is arbitrarily old)
MAX_COG_DELAY = COG_DELAY_MAX


def cog_sensor_delay(speed: np.ndarray, cogs: float) -> np.ndarray:
    """Mean age [s] of an inductive cog-wheel speed reading at its logging instant.

    The sensor reports the mean speed over the last complete cog interval
    T = 2 pi / (cogs |omega|) (:func:`driveline_id.models.components.cog_interval`):
    on average one interval old. Clipped to ``MAX_COG_DELAY`` (very low speeds).
    """
    w = np.maximum(np.abs(np.asarray(speed, dtype=float)), 1e-6)
    return np.minimum(cog_interval(w, float(cogs)), MAX_COG_DELAY)


def cog_shifted_times(t: np.ndarray, speed: np.ndarray, cogs: float) -> np.ndarray:
    """The instants [s] that cog-wheel readings ``speed`` logged at ``t`` describe:
    each moved back by its :func:`cog_sensor_delay` (sort them before interpolating:
    where the speed falls fast the order may change)."""
    return np.asarray(t, dtype=float) - cog_sensor_delay(speed, cogs)


def prepare_grid(raw: RawSamples, rate_hz: float, filter_hz: float | None,
                 cogs: dict[str, float] | None = None, source: str = "log"
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform grid ``(t, y, u)`` from logged samples: cog timing, resampling, filter.

    Each speed sample is first placed at the instant it describes
    (:func:`cog_shifted_times` with its sensor's cogs, if ``cogs`` names it), then
    every signal is interpolated linearly onto the grid and low-pass filtered
    (:func:`lowpass`, if ``filter_hz``).
    """
    x_raw = np.column_stack([raw.y, raw.u])
    t, x = resample(raw.t, x_raw, rate_hz)
    for c, name in enumerate(OUTPUTS):
        n_cogs = (cogs or {}).get(name)
        # a channel on its own clock is NaN at the other channels' instants
        ok = np.isfinite(raw.y[:, c])
        if not ok.any():
            x[:, c] = np.nan                 # a speed the log lacks
            continue
        if n_cogs or not ok.all():
            t_c, y_c = raw.t[ok], raw.y[ok, c]
            if n_cogs:
                t_c = cog_shifted_times(t_c, y_c, float(n_cogs))
            order = np.argsort(t_c, kind="stable")
            x[:, c] = np.interp(t, t_c[order], y_c[order])
    if filter_hz:
        try:
            x = lowpass(x, rate_hz, float(filter_hz))
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None
    return t, np.ascontiguousarray(x[:, :3]), np.ascontiguousarray(x[:, 3])


def preprocess(log: Log, rate_hz: float = TRUCK_RATE_HZ, filter_hz: float | None = TRUCK_FILTER_HZ,
               cogs: dict[str, float] | None = None) -> Prepared:
    """Resample a log onto a uniform grid and low-pass filter it (thesis section 3.2).

    Parameters
    ----------
    log : Log
        A validated log (:func:`driveline_id.logs.read_log`).
    rate_hz : float
        Grid rate [Hz]; the grid starts at the log's first time stamp.
    filter_hz : float or None
        Cutoff of the zero-phase 4th-order Butterworth low-pass [Hz], applied
        to the speeds and to u alike; None or 0 for no filter.
    cogs : dict, optional
        Cogs per revolution of the speed sensors (``engine_speed``,
        ``transmission_speed``, ``wheel_speed``), e.g. from the vehicle config. Each
        speed sample is then placed at the mean instant it describes,
        :func:`cog_sensor_delay` before its time stamp, before the resampling:
        without it, a 100-cog wheel sensor at 2 rad/s lags by 30 ms and biases
        the stiffness by several per cent.

    Returns
    -------
    Prepared

    Raises
    ------
    InputError
        If the cutoff is at or above the grid's Nyquist frequency, or the log
        is too short for the filter.
    """
    if filter_hz is not None and filter_hz < 0:
        raise InputError(f"filter cutoff must be positive (or 0 for none), got {filter_hz} Hz")
    filt = float(filter_hz) if filter_hz else None
    if filt is not None:
        _sos(rate_hz, filt, 4)  # check the cutoff before the work
    raw = RawSamples(np.asarray(log.time, dtype=float),
                     np.column_stack([log.engine_speed, log.transmission_speed,
                                      log.wheel_speed]).astype(float),
                     np.asarray(log.u, dtype=float))
    used = {k: float(v) for k, v in (cogs or {}).items() if v} or None
    t, y, u = prepare_grid(raw, rate_hz, filt, used, log.path)
    return Prepared(t=t, y=y, u=u, rate_hz=float(rate_hz), filter_hz=filt, gear=log.gear,
                    source=log.path, sha256=log.sha256, raw=raw, cog_shift=used)


def split(prep: Prepared, fraction: float = 0.5,
          split_time: float | None = None) -> tuple[Prepared, Prepared]:
    """Split prepared data into an estimation part and a validation part.

    The estimation part is the samples before the split point, the validation
    part the samples from it on; they do not overlap.

    Parameters
    ----------
    prep : Prepared
        The data to split.
    fraction : float
        Share of the duration that goes to estimation, in (0, 1); used when
        ``split_time`` is None.
    split_time : float, optional
        Split point [s], on the data's time axis.

    Returns
    -------
    (Prepared, Prepared)
        Estimation part, validation part.

    Raises
    ------
    InputError
        If the split point is outside the data or leaves a part shorter than 2 s.
    """
    t = prep.t
    if split_time is None:
        if not 0.0 < fraction < 1.0:
            raise InputError(f"split fraction must be between 0 and 1, got {fraction}")
        split_time = t[0] + fraction * (t[-1] - t[0])
        how = f"split fraction {fraction:g} (time {split_time:.2f} s)"
    else:
        how = f"split time {split_time:g} s"
        if not t[0] < split_time < t[-1]:
            raise InputError(
                f"{prep.source}: {how} is outside the data ({t[0]:g}-{t[-1]:g} s)"
            )
    k = int(np.searchsorted(t, split_time - 1e-9 * prep.dt, side="left"))
    est, val = prep._take(slice(0, k)), prep._take(slice(k, None))
    short = [(name, p) for name, p in (("estimation", est), ("validation", val))
             if len(p) < 2 or p.duration < MIN_PART_SECONDS]
    if short:
        name, p = short[0]
        raise InputError(
            f"{prep.source}: {how} leaves the {name} part {p.duration:.2f} s long "
            f"(data {t[0]:g}-{t[-1]:g} s); each part needs at least {MIN_PART_SECONDS:g} s. "
            f"Move the split or use a longer log."
        )
    return est, val
