"""Controller synthesis from Python: :func:`synth_speed` and :func:`synth_gearshift`.

The designs of ``drvid synth speed`` (LQG/LTR with active damping and RQV feel,
thesis ch. 5) and ``drvid synth gearshift`` (transmission torque to zero, ch. 6),
each also sampled for an ECU (:mod:`driveline_id.synthesis.ecu`), with the
``drvid.controller/2`` document the commands write.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError
from ..params import ParamsFile, write_yaml_atomic
from .model import Model, read_params

if TYPE_CHECKING:
    import control
    import pandas as pd

#: the header ``drvid synth`` writes above a controller document
HEADER = "drvid controller (README, drvid synth); u in Nm, speeds in rad/s"


class Controller:
    """A speed or gear-shift controller designed by :func:`synth_speed` or
    :func:`synth_gearshift`.

    Attributes
    ----------
    document : dict
        The ``drvid.controller/2`` document (docs/file-formats.md), with ``discrete:``.
    design
        The continuous design (:class:`~driveline_id.synthesis.speed.SpeedDesign` or
        :class:`~driveline_id.synthesis.gearshift.ShiftDesign`).
    runs : dict
        The simulated examples (5.1 or 6.1) per plant and run.
    sampled
        The sampled controller for the ECU
        (:class:`~driveline_id.synthesis.discrete.DiscreteController`).
    """

    def __init__(self, document: dict, design: Any, runs: dict, sampled: Any) -> None:
        self.document = document
        self.design = design
        self.runs = runs
        self.sampled = sampled

    def __repr__(self) -> str:
        return f"Controller({self.kind!r}, gear={self.document['gear']})"

    @property
    def kind(self) -> str:
        """``speed`` or ``gearshift``."""
        return str(self.document["kind"])

    @property
    def gains(self) -> dict[str, Any]:
        """The control law's gains: ``Kx`` (state feedback, Nm per state unit), ``K0``,
        ``Kl`` and, for the speed controller, ``Kr`` (u = K0 x30 + Kr r + Kl l - Kx x)."""
        return dict(self.document["gains"])

    @property
    def margins(self) -> dict[str, float]:
        """Phase margin [deg], gain margin (factor) and their frequencies [rad/s] of the
        loop F_y G with the observer."""
        return dict(self.document["margins"])

    @property
    def closed_loop_poles(self) -> np.ndarray:
        """Closed-loop poles [1/s] (complex)."""
        return np.array([complex(*p) if isinstance(p, list) else complex(p)
                         for p in self.document["closed_loop_poles"]])

    @property
    def loop(self) -> control.StateSpace:
        """The loop transfer F_y G (5.39) broken at the plant input."""
        return self.design.loop

    @property
    def simulations(self) -> pd.DataFrame:
        """The figures of the simulated examples, one row per plant and run."""
        import pandas as pd

        sims = self.document["figures"]["simulations"]
        rows = {(pl, n): {k: v for k, v in f.items() if k != "description"}
                for pl, rr in sims.items() for n, f in rr.items()}
        df = pd.DataFrame.from_dict(rows, orient="index")
        if len(df):
            df.index = pd.MultiIndex.from_tuples(df.index, names=["plant", "run"])
        return df

    def to_yaml(self, path: str | Path) -> Path:
        """Write the controller document (as ``drvid synth --out``), atomically."""
        write_yaml_atomic(path, self.document, header=HEADER)
        return Path(path)


def _model(params: Model | ParamsFile | str | Path, vehicle: str | None) -> Model:
    if isinstance(params, Model):
        return params if vehicle is None else Model(params.document, path=params.path,
                                                    vehicle=vehicle)
    if isinstance(params, ParamsFile):
        return Model(params.raw, path=params.path, vehicle=vehicle)
    return read_params(params, vehicle=vehicle)


def _sampled(doc: dict, design: Any, model: Model, kind: str, ecu: dict) -> Any:
    from ..synthesis import ecu as ecu_mod

    verify = ecu.pop("verify_on")
    vpf = _model(verify, None).params_file if verify is not None else None
    return ecu_mod.add_sampled(doc, design, kind=kind, vehicle=model.vehicle,
                               pf=model.params_file, verify_pf=vpf, **ecu)


def _synth(kind: str, params: Model | ParamsFile | str | Path, gear: int | None,
           vehicle: str | None, ecu: dict, design: dict) -> Controller:
    from ..synthesis.gearshift import synthesise_gearshift
    from ..synthesis.speed import synthesise_speed

    model = _model(params, vehicle)
    run = synthesise_speed if kind == "speed" else synthesise_gearshift
    ecu.update(run_simulations=design["run_simulations"], plot_dir=design["plot_dir"],
               dt=design["dt"])
    try:
        doc, des, runs = run(model.params_file, model.vehicle, gear=gear, **design)
        sampled = _sampled(doc, des, model, kind, ecu)
    except ValueError as exc:
        raise ConfigError(f"params file {model.path or 'in memory'}: {exc}") from None
    return Controller(doc, des, runs, sampled)


def synth_speed(params: Model | ParamsFile | str | Path, gear: int | None = None, *,
                vehicle: str | None = None, ts: float = 0.01, torque_resolution: float = 1.0,
                sensor_lag: float | str = "auto", verify_on: Model | str | Path | None = None,
                run_simulations: bool = True, plot_dir: str | Path | None = None,
                dt: float = 1e-3, **design: Any) -> Controller:
    """LQG/LTR speed controller with active damping and RQV feel (``drvid synth speed``).

    Parameters
    ----------
    params
        A :class:`Model` (a fit) or a params file.
    gear
        Gear to design for (default the params'; another needs a physical set).
    vehicle
        Vehicle config (default: the one the params name).
    ts, torque_resolution
        Sampling time of the ECU controller [s] and its torque resolution [Nm].
    sensor_lag
        Lag on the controller's sensor for the sampled margins [s], or ``auto``.
    verify_on
        Params of a plant to check the sampled controller on (any model and effects).
    run_simulations
        Simulate Example 5.1 (RQV against LQG, on Model 1 and Model 3).
    plot_dir
        Folder for the PNG plots (None: none).
    dt
        RK4 step of the simulations [s].
    **design
        ``eta`` (control weight of (5.6), 5e-8), ``alpha`` (reference pole, 1e-4
        1/s), ``beta_l`` (RQV feel (5.26), 0..1), ``sensor`` (``engine`` or
        ``wheel``), ``rho`` (LTR), ``wheel_speed`` [rad/s], ``load`` [Nm],
        ``reference`` [rad/s], ``load_estimator``, ``load_noise``.

    Returns
    -------
    Controller
        Gains, margins, poles, simulations and the controller document.

    Raises
    ------
    ConfigError
        Parameters that give no design (named).
    InputError
        A gear the params cannot serve.
    """
    ecu = dict(Ts=ts, resolution=torque_resolution, sensor_lag=sensor_lag, verify_on=verify_on)
    design.update(run_simulations=run_simulations, plot_dir=plot_dir, dt=dt)
    return _synth("speed", params, gear, vehicle, ecu, design)


def synth_gearshift(params: Model | ParamsFile | str | Path, gear: int | None = None, *,
                    vehicle: str | None = None, ts: float = 0.01,
                    torque_resolution: float = 1.0, sensor_lag: float | str = "auto",
                    verify_on: Model | str | Path | None = None, threshold: float = 50.0,
                    split_method: str = "assumption", run_simulations: bool = True,
                    plot_dir: str | Path | None = None, dt: float = 1e-3,
                    **design: Any) -> Controller:
    """Gear-shift controller driving the transmission torque to zero (``drvid synth
    gearshift``, thesis ch. 6).

    Parameters
    ----------
    params, gear, vehicle, ts, torque_resolution, sensor_lag, verify_on, run_simulations,
    plot_dir, dt
        As :func:`synth_speed`.
    threshold
        |z| [Nm] below which the shift condition counts as reached.
    split_method
        J_m + J_t1 and b_t1 of (6.8): ``assumption`` (Assumption 6.1) or ``physical``.
    **design
        ``eta`` (control weight of (6.40), 0.03), ``alpha``, ``sensor``, ``rho``,
        ``wheel_speed`` [rad/s], ``load`` [Nm], ``load_estimator``, ``load_noise``.

    Returns
    -------
    Controller
        Gains, margins, poles, simulations (Example 6.1) and the controller document.
    """
    ecu = dict(Ts=ts, resolution=torque_resolution, sensor_lag=sensor_lag, verify_on=verify_on,
               threshold=threshold, split_method=split_method)
    design.update(run_simulations=run_simulations, plot_dir=plot_dir, dt=dt,
                  threshold=threshold, split_method=split_method)
    return _synth("gearshift", params, gear, vehicle, ecu, design)
