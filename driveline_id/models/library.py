"""Model presets (Models 1-3), effects, and :func:`build_model`.

A model name is a base preset plus effects joined by ``+`` (docs/models.md),
e.g. ``model1+transmission_sensor_lag+drive_shaft_backlash``. Each effect is a
change to the component chain, not another copy of the equations:

========================== ==================================================
effect                     change to the chain
========================== ==================================================
transmission_sensor_lag    filter 1/(1 + alpha s) on the transmission speed (3.6)
propeller_shaft_flexibility splits the final drive off as its own inertia J_f,
                           joined by a shaft k_p, c_p (2.36)-(2.38)
clutch_flexibility         splits engine and transmission, joined by k_c, c_c:
                           model1 -> model2 (2.44)-(2.46)
clutch_nonlinearity        the clutch spring becomes piecewise linear:
                           model2 -> model3 (2.47)-(2.51)
drive_shaft_backlash       dead zone of half width alpha_b in the drive shaft (2.53)
quadratic_air_drag         0.5 c_w A_a rho_a r_w^3 omega^2 instead of the linear
                           air drag in the wheel friction (2.52)
cog_wheel_averaging        the reading model of inductive cog-wheel sensors on
                           every speed: the mean over the last cog interval, on
                           average one interval 2 pi / (cogs |omega|) old, with
                           the cogs per revolution of each sensor as parameters
coulomb_friction           Coulomb friction Fc1 tanh(omega / 0.1 rad/s) on the
                           first inertia and Fc2 tanh(...) on the last one
                           (components.COULOMB_EPS): for drivelines whose
                           speeds cross zero (a test bench)
========================== ==================================================

The reading model is an output equation only (:meth:`DrivelineModel.h`): it
changes what the sensors report, not the driveline's motion, so linearisation
and synthesis see the same dynamics with or without it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..vehicle import Vehicle, load_vehicle
from .components import (
    OUTPUT_ORDER,
    Chain,
    CogWheelSensor,
    Inertia,
    Output,
    RoadLoad,
    SensorFilter,
    Shaft,
)
from .needs import check_needed
from .parameters import ParameterSpec, lumped_map, spec_for

PRESETS = ("model1", "model2", "model3")
#: effects in canonical order (docs/models.md)
EFFECTS = (
    "transmission_sensor_lag",
    "propeller_shaft_flexibility",
    "clutch_flexibility",
    "clutch_nonlinearity",
    "drive_shaft_backlash",
    "quadratic_air_drag",
    "cog_wheel_averaging",
    "coulomb_friction",
)
#: the effects that are sensor reading models, not driveline physics
SENSOR_EFFECTS = ("cog_wheel_averaging",)
#: cog-wheel sensor parameter of each measured speed
COG_PARAMETERS = {"engine_speed": "cogs_engine", "transmission_speed": "cogs_transmission",
                  "wheel_speed": "cogs_wheel"}
#: starting cogs per revolution of a sensor the vehicle config does not describe
DEFAULT_COGS = 60
#: what each effect needs in the model first (added automatically)
_REQUIRES = {"clutch_nonlinearity": ("clutch_flexibility",)}
#: parameters an effect adds that are fixed unless the user frees them
_EFFECT_FIXED = {
    "propeller_shaft_flexibility": ("J_f", "b_f"),
}
#: parameters fixed by default per structure (thesis section 3.4.4): 6 Hz of data cannot
#: see the clutch mode, so neither its stiffness nor its damping nor the split of the
#: engine-side inertia between engine (J1) and transmission (J2) can be estimated; with
#: them free the NLP wanders along that flat valley. J2 still carries J1 + J2/i_t^2.
_CLUTCH_LINEAR_FIXED = ("k_c", "c_c", "J1")
_CLUTCH_NONLINEAR_FIXED = ("k_c1", "k_c2", "theta_c1", "theta_c2", "c_c", "J1")

OUTPUT_NAMES = ("engine_speed", "transmission_speed", "wheel_speed")
#: starting Coulomb friction without a config value, share of limits.u_max
COULOMB_START = 0.005


@dataclass(frozen=True)
class ModelName:
    """A parsed model name: base preset and the set of effects."""

    base: str
    effects: tuple[str, ...]

    @property
    def canonical(self) -> str:
        return "+".join((self.base, *self.effects))


def parse_model_name(name: str) -> ModelName:
    """Parse ``base+effect+...`` into its canonical form.

    ``model1+clutch_flexibility`` is ``model2``; ``model2+clutch_nonlinearity``
    (or ``model1+clutch_nonlinearity``) is ``model3``.

    Raises
    ------
    ModelError
        Unknown base or effect, or an effect named twice.
    """
    if not isinstance(name, str) or not name.strip():
        raise ModelError(f"empty model name; use one of {', '.join(PRESETS)} "
                         f"optionally followed by +effect ({', '.join(EFFECTS)})")
    parts = [p.strip() for p in name.split("+")]
    base, effects = parts[0], parts[1:]
    if base not in PRESETS:
        hint = " (effects come after a base model, e.g. model1+" + base + ")" \
            if base in EFFECTS else ""
        raise ModelError(f"unknown base model {base!r}{hint}; known models: {', '.join(PRESETS)}")
    seen: set[str] = set()
    for e in effects:
        if e not in EFFECTS:
            raise ModelError(f"unknown effect {e!r} in model {name!r}; known effects: "
                             f"{', '.join(EFFECTS)}")
        if e in seen:
            raise ModelError(f"effect {e!r} named twice in model {name!r}")
        seen.add(e)
    have = set(effects)
    if base in ("model2", "model3"):
        if "clutch_flexibility" in have:
            raise ModelError(f"{base} already has a flexible clutch; drop clutch_flexibility "
                             f"from {name!r}")
        have.add("clutch_flexibility")
    if base == "model3":
        if "clutch_nonlinearity" in have:
            raise ModelError(f"model3 already has the nonlinear clutch; drop "
                             f"clutch_nonlinearity from {name!r}")
        have.add("clutch_nonlinearity")
    for e in list(have):
        have.update(_REQUIRES.get(e, ()))
    if "clutch_nonlinearity" in have:
        new_base = "model3"
    elif "clutch_flexibility" in have:
        new_base = "model2"
    else:
        new_base = "model1"
    rest = tuple(e for e in EFFECTS
                 if e in have and e not in ("clutch_flexibility", "clutch_nonlinearity"))
    return ModelName(new_base, rest)


def _build_chain(mn: ModelName, i_t: float, i_f: float, vehicle: Vehicle) -> Chain:
    eff = set(mn.effects)
    clutch = mn.base in ("model2", "model3")
    prop = "propeller_shaft_flexibility" in eff
    i = i_t * i_f
    wheel_J, wheel_b = ("J3", "b3") if clutch else ("J2", "b2")
    inertias: list[Inertia] = []
    shafts: list[Shaft] = []
    if clutch:
        inertias.append(Inertia("engine", "J1", None, "theta_m_dot", "engine and flywheel"))
        what = "transmission" + ("" if prop else ", propeller shaft, final drive")
        inertias.append(Inertia("transmission", "J2", "b2", "theta_t_dot", what))
        spring = ("k_c1", "k_c2", "theta_c1", "theta_c2") if mn.base == "model3" else None
        shafts.append(Shaft("clutch", "engine", "transmission", 1.0, i_t, "k_c", "c_c",
                            "clutch_torsion", "clutch: theta_m - theta_t i_t",
                            clutch_spring=spring))
        trans_key, trans_ratio = "transmission", 1.0
    else:
        inertias.append(Inertia("engine", "J1", "b1", "theta_m_dot",
                                "engine, transmission" + ("" if prop else ", final drive")))
        trans_key, trans_ratio = "engine", i_t
    k_name, c_name = ("k_d", "c_d") if clutch else ("k", "c")
    if prop:
        # (2.36)-(2.38): the final drive in the propeller-shaft angle theta_p = theta_f i_f
        inertias.append(Inertia("final_drive", "J_f", "b_f", "theta_p_dot", "final drive",
                                scale=1.0 / i_f**2))
        shafts.append(Shaft("propeller_shaft", trans_key, "final_drive", trans_ratio, 1.0,
                            "k_p", "c_p", "propeller_torsion",
                            "propeller shaft: theta_t - theta_p"))
        shafts.append(Shaft("drive_shaft", "final_drive", "wheel", i_f, 1.0, k_name, c_name,
                            "drive_shaft_torsion", "drive shaft: theta_p/i_f - theta_w"))
    else:
        ratio = i_f if clutch else i
        shafts.append(Shaft("drive_shaft", trans_key, "wheel", ratio, 1.0, k_name, c_name,
                            "drive_shaft_torsion",
                            "drive shaft: " + ("theta_t/i_f" if clutch else "theta_m/i")
                            + " - theta_w"))
    inertias.append(Inertia("wheel", wheel_J, wheel_b, "theta_w_dot", "wheels and vehicle"))
    if "coulomb_friction" in eff:
        inertias[0] = replace(inertias[0], coulomb="Fc1")
        inertias[-1] = replace(inertias[-1], coulomb="Fc2")
    if "drive_shaft_backlash" in eff:
        shafts[-1] = replace(shafts[-1], backlash="alpha_b")
    tr = vehicle.truck
    load = RoadLoad("l")
    if "quadratic_air_drag" in eff:
        load = RoadLoad("l", "c_w", 0.5 * tr["A_a"] * tr["rho_a"] * tr["r_w"] ** 3)
    outputs = (
        Output("engine_speed", "engine"),
        Output("transmission_speed", trans_key, 1.0 / trans_ratio),
        Output("wheel_speed", "wheel"),
    )
    sensors: tuple[SensorFilter, ...] = ()
    if "transmission_sensor_lag" in eff:
        sensors = (SensorFilter("transmission_speed", "alpha", "transmission_sensor"),)
    cog_sensors: tuple[CogWheelSensor, ...] = ()
    if "cog_wheel_averaging" in eff:
        cog_sensors = tuple(CogWheelSensor(o, COG_PARAMETERS[o]) for o in OUTPUT_ORDER)
    return Chain(tuple(inertias), tuple(shafts), load, outputs, sensors, cog_sensors)


class DrivelineModel:
    """A driveline model: a component chain with ratios and parameter metadata.

    Parameters
    ----------
    name
        Model name, ``base+effect+...``.
    i_t, i_f
        Transmission and final-drive ratios (the gear's), dimensionless.
    vehicle
        Vehicle config: physical starting values and road-load constants.
    gear
        The gear the ratios belong to (for bookkeeping and defaults), or None.

    Attributes
    ----------
    f : casadi.Function
        ``f(x, u, p) -> dx/dt``, u the torque M_m - M_fr:m [Nm], p the parameter
        vector in :attr:`param_names` order (the load l last).
    g : casadi.Function
        ``g(x, p) -> y``, the engine, transmission and wheel speed as measured [rad/s].
    """

    def __init__(self, name: str, i_t: float, i_f: float, vehicle: Vehicle | None = None,
                 gear: int | None = None) -> None:
        self.vehicle = vehicle if vehicle is not None else load_vehicle()
        self.parsed = parse_model_name(name)
        self.i_t = float(i_t)
        self.i_f = float(i_f)
        self.gear = gear
        self.chain = _build_chain(self.parsed, self.i_t, self.i_f, self.vehicle)
        self.structure = {
            "clutch": self.parsed.base in ("model2", "model3"),
            "propeller": "propeller_shaft_flexibility" in self.parsed.effects,
            "quadratic_drag": "quadratic_air_drag" in self.parsed.effects,
        }
        self.param_names = self._collect_param_names()
        self._defaults = self.lumped_from_physical(self.vehicle.physical)
        for c in self.chain.cog_sensors:
            self._defaults[c.cogs] = float(self.vehicle.sensor_cogs.get(c.output, DEFAULT_COGS))
        self._defaults["l"] = self.vehicle.load_from_slope(0.0)
        for j in self.chain.inertias:
            if j.coulomb is not None and not self._defaults[j.coulomb] > 0:
                # no value known: start at 0.5 % of the torque range, off the bound 0
                self._defaults[j.coulomb] = COULOMB_START * float(self.vehicle.limits["u_max"])
        check_needed(self)           # a zero inertia or stiffness named, not a NaN later
        fixed = set(_CLUTCH_LINEAR_FIXED) if self.parsed.base == "model2" else set()
        if self.parsed.base == "model3":
            fixed |= set(_CLUTCH_NONLINEAR_FIXED)
        for e in self.parsed.effects:
            fixed |= set(_EFFECT_FIXED.get(e, ()))
        # an inertia's and its friction's meaning depend on the structure (J1 of Model 1 is
        # engine, transmission and final drive; of Model 2 the engine alone)
        meaning = {}
        for j in self.chain.inertias:
            meaning[j.J] = f"inertia of the {j.description}"
            if j.b:
                meaning[j.b] = f"viscous friction on the {j.description}"
        self.parameters: list[ParameterSpec] = [
            replace(spec_for(n, float(self._defaults[n]), n in fixed),
                    description=meaning.get(n) or spec_for(n, 0.0).description)
            for n in self.param_names
        ]
        self._build_functions()

    # --- identity -----------------------------------------------------------------
    @property
    def name(self) -> str:
        """Canonical model name, e.g. ``model1+transmission_sensor_lag``."""
        return self.parsed.canonical

    @property
    def base(self) -> str:
        return self.parsed.base

    @property
    def effects(self) -> tuple[str, ...]:
        return self.parsed.effects

    @property
    def state_names(self) -> list[str]:
        return self.chain.state_names

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def is_linear(self) -> bool:
        """Whether the dynamics f are linear (the reading model h may still not be)."""
        return self.base != "model3" and not {"drive_shaft_backlash", "quadratic_air_drag",
                                              "coulomb_friction"} & set(self.effects)

    @property
    def has_cog_sensors(self) -> bool:
        """Whether the model reads its speeds through cog-wheel sensors (h depends on u)."""
        return bool(self.chain.cog_sensors)

    @property
    def cog_parameters(self) -> dict[str, str]:
        """Output name -> cogs parameter of the model's cog-wheel sensors."""
        return {c.output: c.cogs for c in self.chain.cog_sensors}

    @property
    def ratios(self) -> dict[str, float]:
        return {"i_t": self.i_t, "i_f": self.i_f}

    def __repr__(self) -> str:
        return f"DrivelineModel({self.name!r}, i_t={self.i_t}, i_f={self.i_f})"

    def spec(self, name: str) -> ParameterSpec:
        for s in self.parameters:
            if s.name == name:
                return s
        raise ModelError(f"model {self.name} has no parameter {name!r}; it has "
                         f"{', '.join(self.param_names)}")

    def _collect_param_names(self) -> list[str]:
        names: list[str] = []
        for j in self.chain.inertias:
            names.append(j.J)
        for s in self.chain.shafts:
            if s.clutch_spring is not None:
                names.extend(s.clutch_spring)
            else:
                names.append(s.k)
            names.append(s.c)
            if s.backlash is not None:
                names.append(s.backlash)
        for j in self.chain.inertias:
            if j.b is not None:
                names.append(j.b)
        for j in self.chain.inertias:
            if j.coulomb is not None:
                names.append(j.coulomb)
        for f in self.chain.sensors:
            names.append(f.alpha)
        for c in self.chain.cog_sensors:
            names.append(c.cogs)
        if self.chain.load.quadratic_drag is not None:
            names.append(self.chain.load.quadratic_drag)
        names.append("l")
        return names

    def with_sensor_filter_on(self, output: str) -> DrivelineModel:
        """A copy whose sensor filter 1/(1 + alpha s) (3.6) sits on ``output`` instead.

        For closed-loop checks of a controller that reads ``output`` (engine or wheel
        speed) through a sensor with the lag fitted on the transmission speed; the
        parameters stay the same (``alpha``), the filter state is ``<output>_filter``.

        Raises
        ------
        ModelError
            If the model has no sensor filter (no ``transmission_sensor_lag``) or
            ``output`` is not a measured speed.
        """
        if not self.chain.sensors:
            raise ModelError(f"model {self.name} has no sensor filter to move")
        if output not in OUTPUT_NAMES:
            raise ModelError(f"unknown measured speed {output!r}; one of "
                             f"{', '.join(OUTPUT_NAMES)}")
        import copy

        new = copy.copy(self)
        f = self.chain.sensors[0]
        new.chain = replace(self.chain, sensors=(replace(f, output=output,
                                                         state=f"{output}_filter"),))
        new._build_functions()
        return new

    # --- parameters ---------------------------------------------------------------
    def lumped_from_physical(self, physical: dict, truck: dict | None = None) -> dict:
        """Lumped model parameters (4.5)/(4.8) from a physical set (floats or symbols)."""
        tr = truck if truck is not None else self.vehicle.truck
        out = {}
        cogs = {c.cogs for c in self.chain.cog_sensors}
        for n in self.param_names:
            if n == "l" or n in cogs:
                continue
            out[n] = lumped_map(n, self.structure)(physical, tr, self.i_t, self.i_f)
        return out

    def default_values(self) -> dict[str, float]:
        """Starting values from the vehicle's physical set for these ratios, load on a flat road."""
        return {n: float(v) for n, v in self._defaults.items()}

    def parameter_vector(self, values: dict | None = None) -> np.ndarray:
        """Parameter vector in :attr:`param_names` order; missing names take defaults.

        Raises ModelError for a name the model does not have.
        """
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.param_names))
        if unknown:
            raise ModelError(f"model {self.name} has no parameter {unknown[0]!r}; it has "
                             f"{', '.join(self.param_names)}")
        d = self.default_values()
        return np.array([float(values.get(n, d[n])) for n in self.param_names])

    def values_from_vector(self, p: np.ndarray) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.param_names, np.asarray(p).ravel(), strict=True)}

    # --- CasADi functions ---------------------------------------------------------
    def _build_functions(self) -> None:
        n = self.n_states
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u")
        p = ca.SX.sym("p", len(self.param_names))
        pd = {name: p[k] for k, name in enumerate(self.param_names)}
        dx_list = self.chain.rhs(x, u, pd)
        dx = ca.vertcat(*dx_list)
        y = ca.vertcat(*self.chain.measured_outputs(x))
        self.f = ca.Function("f", [x, u, p], [dx], ["x", "u", "p"], ["xdot"])
        self.g = ca.Function("g", [x, p], [y], ["x", "p"], ["y"])
        self._readings: dict[tuple, ca.Function] = {}
        self.h = self.reading_function()
        self._jac = ca.Function(
            "linearisation", [x, u, p],
            [ca.jacobian(dx, x), ca.jacobian(dx, u), ca.jacobian(dx, p[-1]), ca.jacobian(y, x)],
        )

    def reading_function(self, reference: dict[str, float] | None = None) -> ca.Function:
        """``h(x, u, p) -> y``: the speeds as the sensors read them [rad/s].

        With the effect ``cog_wheel_averaging`` each speed passes the cog-wheel
        reading model with the model's cogs parameters (relative to ``reference``,
        the cogs the data's time stamps were already moved back with, if any);
        without it, ``h`` is :attr:`g`. Estimation and validation compare data with
        ``h``; linearisation and synthesis use the dynamics and :attr:`g`.
        """
        # built once per reference: a fit's pass and its trajectories read alike
        key = tuple(sorted((reference or {}).items()))
        if key not in self._readings:
            self._readings[key] = self._reading_function(reference)
        return self._readings[key]

    def _reading_function(self, reference: dict[str, float] | None) -> ca.Function:
        n = self.n_states
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u")
        p = ca.SX.sym("p", len(self.param_names))
        pd = {name: p[k] for k, name in enumerate(self.param_names)}
        if not self.chain.cog_sensors:
            y = ca.vertcat(*self.chain.measured_outputs(x))
        else:
            dx = self.chain.rhs(x, u, pd)
            y = ca.vertcat(*self.chain.readings(x, dx, pd, reference))
        return ca.Function("h", [x, u, p], [y], ["x", "u", "p"], ["y"])

    def rhs(self, x, u, p) -> np.ndarray:
        """Numeric dx/dt for state ``x``, torque ``u`` [Nm] and parameter vector ``p``."""
        return np.asarray(self.f(x, u, p)).ravel()

    def output(self, x, p) -> np.ndarray:
        """Numeric measured speeds (engine, transmission, wheel) [rad/s]."""
        return np.asarray(self.g(x, p)).ravel()

    def readings(self, X: np.ndarray, u: np.ndarray, p,
                 reference: dict[str, float] | None = None) -> np.ndarray:
        """Numeric sensor readings (N, 3) [rad/s] of a trajectory ``X`` (N, n) with
        torques ``u`` (N,) [Nm] (:meth:`reading_function`)."""
        X = np.asarray(X, dtype=float)
        N = X.shape[0]
        pv = self._p(p)
        h = self.h if not reference else self.reading_function(reference)
        return np.asarray(h.map(N)(X.T, np.asarray(u, dtype=float).reshape(1, -1), pv)).T

    @cached_property
    def f_map_outputs(self) -> ca.Function:
        """``g`` mapped over columns of states (for trajectories)."""
        return self.g.map(1)

    # --- analysis ----------------------------------------------------------------
    def _p(self, values) -> np.ndarray:
        if isinstance(values, dict):
            return self.parameter_vector(values)
        return np.asarray(values, dtype=float).ravel()

    def stationary_point(self, values, wheel_speed: float, load: float | None = None
                         ) -> tuple[np.ndarray, float]:
        """Stationary state x0 and torque u0 for a wheel speed [rad/s] and load [Nm].

        Solves f(x, u, p) = 0 with the wheel speed fixed, (5.3)-(5.5); a Newton
        iteration from the linear solution for nonlinear models.
        """
        p = self._p(values).copy()
        if load is not None:
            p[-1] = float(load)
        n = self.n_states
        iw = self.state_names.index("theta_w_dot")
        free = [k for k in range(n) if k != iw]

        def residual(z):
            x = np.empty(n)
            x[iw] = wheel_speed
            x[free] = z[:-1]
            return self.rhs(x, z[-1], p), x

        z = np.zeros(n)
        for _ in range(60):
            r, x = residual(z)
            A, B, _, _ = self._jac(x, z[-1], p)
            J = np.hstack([np.asarray(A)[:, free], np.asarray(B)])
            step = np.linalg.solve(J, -r)
            z = z + step
            if np.max(np.abs(step) / (1.0 + np.abs(z))) < 1e-13:
                break
        r, x = residual(z)
        if not np.all(np.isfinite(x)) or np.max(np.abs(r)) > 1e-6 * (1 + np.max(np.abs(x))):
            raise ModelError(f"no stationary point found for {self.name} at wheel speed "
                             f"{wheel_speed} rad/s, load {p[-1]} Nm")
        return x, float(z[-1])

    def linearise(self, values, x0=None, u0: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Matrices A, B, H, C of dx = A x + B u + H l, y = C x ((4.1), (4.3)-(4.8)).

        For linear models they do not depend on the point; for nonlinear ones the
        point defaults to the stationary point at 2 rad/s wheel speed.
        C has rows engine, transmission, wheel speed as measured.
        """
        p = self._p(values)
        if x0 is None:
            if self.is_linear:
                x0, u0 = np.zeros(self.n_states), 0.0
            else:
                x0, u0 = self.stationary_point(p, 2.0)
        A, B, H, C = self._jac(x0, 0.0 if u0 is None else u0, p)
        return (np.asarray(A), np.asarray(B), np.asarray(H), np.asarray(C))


def build_model(name: str, *, gear: int | None = None, vehicle: Vehicle | str | None = None,
                i_t: float | None = None, i_f: float | None = None) -> DrivelineModel:
    """Build a driveline model by name for a gear or for explicit ratios.

    Parameters
    ----------
    name
        ``model1``, ``model2``, ``model3`` optionally with ``+effect`` s.
    gear
        Gear whose ratios (from the vehicle config) to use, if ``i_t`` is not given.
    vehicle
        Vehicle config or its name/path (default vehicle if None).
    i_t, i_f
        Explicit ratios; they take precedence over the vehicle's (a params file's
        ratios do).

    Examples
    --------
    >>> m = build_model("model1+transmission_sensor_lag", gear=1)
    >>> m.state_names
    ['drive_shaft_torsion', 'theta_m_dot', 'theta_w_dot', 'transmission_sensor']
    """
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    if i_t is None:
        if gear is None:
            raise ModelError("build_model needs a gear or the ratio i_t")
        i_t = veh.transmission_ratio(gear)
    if i_f is None:
        i_f = veh.i_f
    key = (parse_model_name(name).canonical, float(i_t), float(i_f), gear, id(veh))
    model = _built.get(key)
    if model is None:        # (a kept model holds its vehicle, so its id is not reused)
        model = DrivelineModel(name, i_t, i_f, veh, gear)
        _built[key] = model
        while len(_built) > BUILT_KEPT:
            _built.pop(next(iter(_built)))
    return model


#: models built in this process, by (name, ratios, gear, vehicle): a model is not changed
#: once built, and a diagnosis builds the same ones for every refit and validation of a
#: candidate (10 ms each, and 10 ms more for its reading function, kept in the model)
_built: dict[tuple, DrivelineModel] = {}
BUILT_KEPT = 64


def all_effects(name: str) -> set[str]:
    """Every effect model ``name`` has, those its base implies included (``model2`` has
    ``clutch_flexibility``, ``model3`` also ``clutch_nonlinearity``)."""
    mn = parse_model_name(name)
    have = set(mn.effects)
    if mn.base in ("model2", "model3"):
        have.add("clutch_flexibility")
    if mn.base == "model3":
        have.add("clutch_nonlinearity")
    return have


def reads_through_cog_sensors(name: str) -> bool:
    """Whether model ``name`` has the cog-wheel reading model (``cog_wheel_averaging``):
    its data are then taken with their time stamps as logged, since the model itself
    describes the age of every reading."""
    return "cog_wheel_averaging" in parse_model_name(name).effects


def describe_models() -> str:
    """A text listing the presets and effects (for --help and error messages)."""
    return ("models: " + ", ".join(PRESETS) + "; effects: " + ", ".join(EFFECTS))
