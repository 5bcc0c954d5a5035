"""A driveline model with its parameters, as the Python API hands it out.

:class:`Model` wraps a params document (``drvid.params/1``, docs/file-formats.md):
the one :func:`driveline_id.api.fit` computes or the one a params file holds
(:func:`read_params`). Its tables are pandas DataFrames, its linearisation a
python-control ``StateSpace``; :meth:`Model.to_yaml` writes the same file
``drvid fit`` writes.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError, UsageError
from ..params import ParamsFile, entry_value, params_from_document, write_yaml_atomic

if TYPE_CHECKING:
    import control
    import pandas as pd

    from ..models import DrivelineModel
    from ..vehicle import Vehicle
    from .checks import Diagnosis, Validation
    from .synth import Controller

#: columns of :attr:`Model.parameters`
PARAMETER_COLUMNS = ("value", "std", "unit", "description", "fixed", "flag")
#: the outputs of :meth:`Model.state_space`: the speeds as measured [rad/s]
SPEEDS = ("engine_speed", "transmission_speed", "wheel_speed")
#: its inputs: the torque u = M_m - M_fr:m and the load l, both [Nm]
INPUTS = ("u", "l")
#: the name a document that lives only in memory goes by (validation labels, messages)
UNSAVED_NAME = "params.yaml"


class Model:
    """A driveline model and its parameter values (a fit's or a params file's).

    Parameters
    ----------
    document
        The params document (``drvid.params/1``) as a dict.
    path
        The file it was read from or written to; None while it lives only in memory.
    vehicle
        The vehicle config; by default the one the document names (``vehicle:``).
    header
        Comment lines :meth:`to_yaml` writes above the document.

    Attributes
    ----------
    document : dict
        The params document; :meth:`to_yaml` writes it unchanged.
    path : str or None
        Where the document lives on disk.
    """

    def __init__(self, document: dict, *, path: str | None = None,
                 vehicle: Vehicle | str | None = None, header: str | None = None) -> None:
        self.document = document
        self.path = path
        self._vehicle_arg = vehicle
        self.header = header

    def __repr__(self) -> str:
        where = f", path={self.path!r}" if self.path else ""
        return f"{type(self).__name__}({self.name!r}, gear={self.gear}{where})"

    # --- identity -------------------------------------------------------------------
    @property
    def name(self) -> str:
        """Model name with its effects, e.g. ``model1+transmission_sensor_lag``."""
        return "+".join([self.document["model"], *(self.document.get("effects") or [])])

    @property
    def gear(self) -> int:
        """The gear the lumped parameters belong to."""
        return int(self.document["gear"])

    @property
    def ratios(self) -> dict[str, float]:
        """Transmission and final-drive ratios i_t, i_f of :attr:`gear` (dimensionless)."""
        return {k: float(v) for k, v in self.document["ratios"].items()}

    @cached_property
    def params_file(self) -> ParamsFile:
        """The document checked like a params file (names, physical ranges).

        Raises
        ------
        ConfigError
            A missing key, an unknown parameter or a value outside its range.
        """
        return params_from_document(self.document, self.path or UNSAVED_NAME)

    @cached_property
    def vehicle(self) -> Vehicle:
        """The vehicle config: the one given, else the one the document names.

        Raises
        ------
        ConfigError
            The named config cannot be loaded (pass ``vehicle=`` to name another).
        """
        from ..vehicle import Vehicle, load_vehicle

        if isinstance(self._vehicle_arg, Vehicle):
            return self._vehicle_arg
        name = self._vehicle_arg or self.document.get("vehicle")
        try:
            return load_vehicle(name)
        except ConfigError as exc:
            if self._vehicle_arg is None and name:
                raise ConfigError(f"{self.path or UNSAVED_NAME}: vehicle {name!r}: {exc} "
                                  f"(pass vehicle= to name another)") from None
            raise

    # --- tables ---------------------------------------------------------------------
    @property
    def values(self) -> dict[str, float]:
        """Every parameter value at full precision, the load ``l`` [Nm] included."""
        return dict(self.params_file.values)

    @property
    def parameters(self) -> pd.DataFrame:
        """One row per model parameter (index: its name), fixed ones too.

        Columns: ``value`` (full precision), ``std`` (NaN where none), ``unit``,
        ``description``, ``fixed`` (bool) and ``flag`` ("at bound", "poorly determined
        (relative std > 20 %)", or empty). The load is :attr:`load`.
        """
        return _table(self.document["parameters"], self._specs)

    @property
    def physical(self) -> pd.DataFrame:
        """The gear-independent parameters of a fit over several gears (``J_in``,
        ``J_out``, ``b_in``, ``b_out``; columns as :attr:`parameters`); empty otherwise."""
        return _table(self.document.get("physical") or {}, {})

    @property
    def load(self) -> float:
        """The load l = r_w m (c_r1 + g sin(slope)) of the first log [Nm], (4.2)."""
        return float(self.values.get("l", np.nan))

    @property
    def correlation(self) -> pd.DataFrame:
        """Correlations between the estimated parameters (Gauss-Newton, at the optimum);
        empty for a document without them (a params file written by hand)."""
        import pandas as pd

        corr = self.document.get("correlation") or {}
        names = list(corr.get("names") or [])
        matrix = np.asarray(corr.get("matrix") or np.zeros((0, 0)), dtype=float)
        return pd.DataFrame(matrix.reshape(len(names), len(names)), index=names, columns=names)

    @property
    def covariance(self) -> pd.DataFrame:
        """Covariance of the estimated parameters, cov_ij = rho_ij s_i s_j, in the
        parameters' units (from :attr:`correlation` and the standard deviations)."""
        corr = self.correlation
        std = self._stds(list(corr.index))
        return corr * np.outer(std, std)

    @property
    def fit_percent(self) -> pd.DataFrame:
        """Fit % 100 (1 - ||y - y_hat|| / ||y - mean y||) per speed, and the cost (3.2)
        per sample, of every log and part (index: ``file``, ``part``)."""
        import pandas as pd

        doc = self.document
        trials = doc.get("trials") or [{"file": (doc.get("data") or {}).get("files", [""])[0],
                                        "fit": doc.get("fit") or {}}]
        rows = []
        for tr in trials:
            for part, figures in (tr.get("fit") or {}).items():
                rows.append({"file": tr["file"], "part": part,
                             **figures.get("nrmse_fit_percent", {}),
                             "cost_per_sample": figures.get("cost_per_sample", np.nan)})
        cols = ["file", "part", *SPEEDS, "cost_per_sample"]
        return pd.DataFrame(rows, columns=cols).set_index(["file", "part"])

    # --- the model ------------------------------------------------------------------
    def driveline(self, gear: int | None = None) -> tuple[DrivelineModel, dict[str, float]]:
        """The :class:`~driveline_id.models.DrivelineModel` of ``gear`` and its values.

        ``gear`` defaults to :attr:`gear`; another gear needs the gear-independent
        :attr:`physical` set of a fit over several gears (J1, b1 rebuilt for the
        gear's ratio, (4.5)).

        Raises
        ------
        UsageError
            Another gear and no physical set.
        """
        from ..models import build_model
        from ..validate import values_for_gear

        pf = self.params_file
        g = self.gear if gear is None else int(gear)
        if g != pf.gear and not pf.physical:
            raise UsageError(f"{self.path or UNSAVED_NAME} holds the lumped parameters of "
                             f"gear {pf.gear} and no gear-independent physical: set; fit logs "
                             f"of several gears together for a model of gear {g}")
        values, ratios = values_for_gear(pf, g, self.vehicle, f"gear {g}")
        values.setdefault("l", self.load)
        m = build_model(self.name, gear=g, vehicle=self.vehicle, i_t=ratios["i_t"],
                        i_f=ratios["i_f"])
        return m, {k: v for k, v in values.items() if k in m.param_names}

    def state_space(self, gear: int | None = None) -> control.StateSpace:
        """The linearised model dx/dt = A x + B u + H l, y = C x ((4.1), (4.3)-(4.8)).

        Parameters
        ----------
        gear
            The gear (default :attr:`gear`; another one needs :attr:`physical`).

        Returns
        -------
        control.StateSpace
            Inputs ``u`` (torque M_m - M_fr:m [Nm]) and ``l`` (load [Nm]): the input
            matrix is [B H]; outputs the engine, transmission and wheel speed as
            measured [rad/s] (through the sensor filter (3.6) where the model has
            it; D = 0); states the model's, e.g. ``drive_shaft_torsion`` [rad],
            ``theta_m_dot``, ``theta_w_dot`` [rad/s] for Model 1. A nonlinear model
            is linearised at its stationary point at 2 rad/s wheel speed and its load.
        """
        import control

        m, values = self.driveline(gear)
        A, B, H, C = m.linearise(values)
        return control.ss(A, np.hstack([B, H]), C, np.zeros((C.shape[0], len(INPUTS))),
                          inputs=list(INPUTS), outputs=list(SPEEDS), states=m.state_names,
                          name=m.name)

    # --- files and further steps ----------------------------------------------------
    def to_yaml(self, path: str | Path) -> Path:
        """Write the params file (the same file ``drvid fit`` writes), atomically.

        Returns the path written; :attr:`path` becomes it.

        Raises
        ------
        UsageError
            ``path`` is a file this process read, or not a regular file.
        InputError
            The folder cannot be written.
        """
        write_yaml_atomic(path, self.document, header=self.header)
        self.path = str(path)
        self.__dict__.pop("params_file", None)    # its path (validation labels) changed
        return Path(path)

    def validate(self, logs: str | Path | list | None = None, **options: Any) -> Validation:
        """:func:`driveline_id.api.validate` of this model."""
        from .checks import validate

        return validate(self, logs, **options)

    def diagnose(self, logs: str | Path | list | None = None, **options: Any) -> Diagnosis:
        """:func:`driveline_id.api.diagnose` starting from this model."""
        from .checks import diagnose

        return diagnose(self, logs, **options)

    def synth_speed(self, **options: Any) -> Controller:
        """:func:`driveline_id.api.synth_speed` for this model."""
        from .synth import synth_speed

        return synth_speed(self, **options)

    def synth_gearshift(self, **options: Any) -> Controller:
        """:func:`driveline_id.api.synth_gearshift` for this model."""
        from .synth import synth_gearshift

        return synth_gearshift(self, **options)

    # --- helpers --------------------------------------------------------------------
    @cached_property
    def _specs(self) -> dict:
        """Unit and description of each parameter from the model library (a hand-written
        file may leave them out)."""
        try:
            m, _ = self.driveline()
        except (ConfigError, UsageError):
            return {}
        return {s.name: s for s in m.parameters}

    def _stds(self, names: list[str]) -> np.ndarray:
        entries = {**(self.document.get("physical") or {}), **self.document["parameters"]}
        return np.array([float((entries.get(n) or {}).get("std") or np.nan) for n in names])


def _table(entries: dict, specs: dict) -> pd.DataFrame:
    """A parameters DataFrame from a document's ``parameters:`` (or ``physical:``)."""
    import pandas as pd

    rows = {}
    for name, e in entries.items():
        e = e if isinstance(e, dict) else {"value": e}
        spec = specs.get(name)
        std = e.get("std")
        rows[name] = {
            "value": float(entry_value(e)),
            "std": float(std) if std is not None else np.nan,
            "unit": e.get("unit") or (spec.unit if spec else ""),
            "description": e.get("description") or (spec.description if spec else ""),
            "fixed": bool(e.get("fixed", False)),
            "flag": e.get("flag", ""),
        }
    df = pd.DataFrame.from_dict(rows, orient="index", columns=list(PARAMETER_COLUMNS))
    df.index.name = "parameter"
    return df


def read_params(path: str | Path, *, vehicle: Vehicle | str | None = None) -> Model:
    """Read a params file (``drvid.params/1``) as a :class:`Model`.

    Parameters
    ----------
    path
        The file, e.g. what ``drvid fit`` wrote or one written by hand.
    vehicle
        Vehicle config (name, path or :class:`~driveline_id.vehicle.Vehicle`); by
        default the one the file names.

    Raises
    ------
    ConfigError
        A missing file, another schema, a missing or mistyped key, an unknown
        parameter or a value outside its physical range (named).
    """
    from ..params import read_params as read_file

    pf = read_file(path)
    model = Model(pf.raw, path=str(path), vehicle=vehicle)
    model.__dict__["params_file"] = pf      # already checked
    return model
