"""Fitting from Python: :func:`fit` and its result :class:`Fit`.

The same pipeline as ``drvid fit`` (:func:`driveline_id.pipeline.run_fit`: read,
resample, 6 Hz zero-phase filter, split, multiple shooting on cost (3.2),
output-error validation on each log's held-out part) and the same params
document (:func:`driveline_id.pipeline.params_document`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import UsageError
from ..models.gears import SPLIT_NAMES
from ..pipeline import Settings
from .model import SPEEDS, Model

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

    from ..estimate import FitResult
    from ..pipeline import Evaluation, PreparedLog

#: Settings fields :func:`fit` takes as keywords (model, gear and vehicle are arguments)
SETTINGS = tuple(f.name for f in dataclasses.fields(Settings)
                 if f.name not in ("model", "gear", "vehicle"))


class Fit(Model):
    """The outcome of :func:`fit`: a :class:`Model` with the fit's data and solver result.

    Attributes
    ----------
    result : driveline_id.estimate.FitResult
        The estimator's result (trajectories, loads, full-precision covariance).
    logs : list of driveline_id.pipeline.PreparedLog
        The logs as prepared (resampled, filtered, split).
    evaluations : list
        Per log, the output-error simulation on its validation part (None without one).
    settings : driveline_id.pipeline.Settings
        The settings of the fit.
    """

    def __init__(self, document: dict, result: FitResult, logs: list[PreparedLog],
                 evaluations: list[Evaluation | None], settings: Settings, vehicle,
                 header: str) -> None:
        super().__init__(document, vehicle=vehicle, header=header)
        self.result = result
        self.logs = logs
        self.evaluations = evaluations
        self.settings = settings

    @property
    def correlation(self) -> pd.DataFrame:
        """Correlations between the free parameters at full precision (the file keeps
        four digits)."""
        import pandas as pd

        names = list(self.result.free_names)
        return pd.DataFrame(np.asarray(self.result.correlation, dtype=float).reshape(
            len(names), len(names)), index=names, columns=names)

    def _stds(self, names: list[str]) -> np.ndarray:
        return np.array([float(self.result.theta_std.get(n, np.nan)) for n in names])

    @property
    def warnings(self) -> list[str]:
        """What the data preparation and the gate noted per log (bridged gaps, ...)."""
        return [w for lg in self.logs for w in lg.warnings]

    def plot(self, log: int = 0) -> Figure:
        """Measured and fitted speeds of one log: :func:`plot_fit`."""
        return plot_fit(self, log)


def _as_paths(logs: str | Path | Sequence[str | Path]) -> list[str]:
    if isinstance(logs, (str, Path)):
        return [str(logs)]
    paths = [str(p) for p in logs]
    if not paths:
        raise UsageError("fit needs at least one log")
    return paths


def _settings(model: str | None, gear: int | None, vehicle: str | None,
              options: Mapping[str, Any]) -> Settings:
    """:class:`Settings` from keywords, with the checks ``drvid fit`` makes on ``fix``; the
    model, grid and filter not given: the vehicle's (a truck: 100 Hz and 6 Hz; another
    plant: from its data), as ``drvid fit``."""
    from ..models import build_model
    from ..params import check_parameter_values
    from ..pipeline import command_line_rates, default_model
    from ..vehicle import load_vehicle

    unknown = sorted(set(options) - set(SETTINGS))
    if unknown:
        raise UsageError(f"fit has no setting {unknown[0]!r}; the settings are "
                         f"{', '.join(SETTINGS)}")
    opts = dict(options)
    opts["fix"] = {str(k): float(v) for k, v in dict(opts.get("fix") or {}).items()}
    opts["init"] = {str(k): float(v) for k, v in dict(opts.get("init") or {}).items()}
    opts["free"] = tuple(opts.get("free") or ())
    veh = load_vehicle(vehicle)
    model = model or default_model(veh)
    if "auto_filter" not in opts:
        # a filter_hz given as None means no filter; one not given, the plant's default
        filt = (opts["filter_hz"] or 0.0) if "filter_hz" in opts else None
        opts["rate_hz"], opts["filter_hz"], opts["auto_filter"] = command_line_rates(
            veh, opts.get("rate_hz"), filt)
    target = build_model(model, gear=gear or 1, vehicle=veh)
    bad = [n for n in opts["fix"] if n not in target.param_names and n not in SPLIT_NAMES]
    if bad:
        raise UsageError(f"fix {bad[0]}: {target.name} has no parameter {bad[0]!r} "
                         f"(it has {', '.join(target.param_names)})")
    check_parameter_values(opts["fix"], target, "fix", error=UsageError)
    return Settings(model=model, gear=gear, vehicle=vehicle, **opts)


def fit_settings(logs: Sequence[str], settings: Settings,
                 progress: Callable[[int, float, float], None] | None = None) -> Fit:
    """Fit ``logs`` jointly with ``settings`` (what :func:`fit` and ``drvid fit`` run).

    Raises
    ------
    InputError, SolverError
        Bad data (file, column and row named) or a failed solve.
    """
    from ..pipeline import params_document, run_fit

    res, prepared, vals, veh = run_fit(list(logs), settings, progress)
    doc = params_document(res, prepared, vals, veh, settings)
    header = f"drvid fit: {res.model_name} on {', '.join(str(p) for p in logs)}"
    return Fit(doc, res, prepared, vals, settings, veh, header)


def fit(logs: str | Path | Sequence[str | Path], model: str | None = None,
        gear: int | None = None, vehicle: str | None = None, *,
        progress: Callable[[int, float, float], None] | None = None,
        **settings: Any) -> Fit:
    """Estimate a driveline model's parameters from logs, like ``drvid fit``.

    Multiple shooting on the cost (3.2) with CasADi and IPOPT; several logs are
    fitted together (same gear: all parameters shared; several gears: the
    gear-independent physical ones), each with its own initial state and load.

    Parameters
    ----------
    logs
        One log or several (CSV, Parquet or MDF4; docs/log-format.md).
    model
        Model and effects, e.g. ``model1+transmission_sensor_lag`` (docs/models.md);
        by default the vehicle config's model, else Model 1 with the sensor lag (3.6)
        read through cog-wheel sensors.
    gear
        The engaged gear; by default the logs' ``gear`` column.
    vehicle
        Vehicle config name or YAML file; by default ``scania_144l530``.
    progress
        Called as ``progress(iteration, cost, constraint_violation)`` per solver iteration.
    **settings
        Any field of :class:`driveline_id.pipeline.Settings`, the options of
        ``drvid fit``: ``split`` (fraction for estimation, default 0.5),
        ``split_time`` [s], ``discretisation`` (``rk4`` or ``euler``), ``substeps``,
        ``rate_hz`` (grid; a truck 100 Hz, another plant from its data), ``filter_hz``
        (a truck 6 Hz, another plant from its data; None: no filter),
        ``fix`` ({name: value}), ``free`` (names), ``init`` ({name: start value}),
        ``columns`` (column map file), ``max_iter``, ``cog_correction``,
        ``max_duration`` [s], ``max_time`` [s], ``segments``, ``dbc``, ``j1939``.

    Returns
    -------
    Fit
        Parameters, covariance, fit %, the params document (:meth:`Fit.to_yaml`)
        and the linearised model (:meth:`Fit.state_space`).

    Raises
    ------
    UsageError
        An unknown setting, or a ``fix`` the model does not have or out of range.
    InputError
        Bad data (the file, column and row are named).
    SolverError
        The solver failed.

    Examples
    --------
    >>> import driveline_id as drv
    >>> f = drv.fit("data/trial1.csv")                       # doctest: +SKIP
    >>> f.parameters.loc["k", ["value", "std", "unit"]]      # doctest: +SKIP
    """
    return fit_settings(_as_paths(logs), _settings(model, gear, vehicle, settings), progress)


def plot_fit(result: Fit, log: int = 0) -> Figure:
    """Measured and fitted speeds of one log of a fit (thesis fig. 3.9, 3.11).

    Three panels (engine, transmission, wheel speed [rad/s] against time [s]):
    the measured speeds, the fit on the estimation part and the output-error
    simulation on the validation part, each labelled with its fit %.

    Raises
    ------
    UsageError
        ``log`` is not the index of a fitted log.
    """
    from ..estimate import fit_percent
    from ..report import _plt

    if not 0 <= log < len(result.logs):
        raise UsageError(f"log {log}: the fit has {len(result.logs)} log(s), numbered from 0")
    res, lg, ev = result.result, result.logs[log], result.evaluations[log]
    fig, axes = _plt().subplots(3, 1, figsize=(10, 8), sharex=True)
    parts = [("estimation", res.datasets[log].t, res.datasets[log].y, res.y_hat[log])]
    if ev is not None:
        parts.append(("validation", ev.t, ev.y, ev.y_hat))
    for j, (ax, ch) in enumerate(zip(axes, SPEEDS, strict=True)):
        for part, t, y, y_hat in parts:
            ax.plot(t, y[:, j], "-", color="0.3", lw=0.8)
            ax.plot(t, y_hat[:, j], "--", lw=1.0,
                    label=f"{part}: fit {fit_percent(y, y_hat)[j]:.1f} %")
        ax.set_ylabel(f"{ch.replace('_', ' ')}\n[rad/s]")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.name} on {Path(lg.label).name} (grey: measured)", fontsize=9)
    fig.tight_layout()
    return fig
