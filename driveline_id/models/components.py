"""Driveline components in the style of Modelica's Rotational library.

A driveline is a chain of rotating :class:`Inertia` s joined by :class:`Shaft` s
(spring-damper flexibilities, possibly with a backlash dead zone or a
piecewise-linear clutch spring), with ideal gear ratios on either side of each
shaft, a road load on the last inertia and first-order sensor filters on the
measured speeds. The component equations here are the only place the physics
is written; :mod:`driveline_id.models.chain` assembles them into a right-hand
side that serves simulation, estimation, linearisation and synthesis.

Smooth approximations (the estimator is gradient based, so every torque must be
continuously differentiable):

* backlash dead zone (2.53): ``dz(x) = ramp(x - a) - ramp(-x - a)`` with
  ``ramp(z) = (z + sqrt(z^2 + eps^2)) / 2``, eps = ``BACKLASH_EPS`` rad; the
  damping acts only in contact, weighted by ``d dz/dx`` in [0, 1]. With a = 0
  both reduce exactly to the linear shaft.
* clutch spring (2.47)-(2.48): ``M(x) = k_c1 x + (k_c2 - k_c1) [ramp(x - th1) -
  ramp(-x - th1)] + (k_stop - k_c2) [ramp(x - th2) - ramp(-x - th2)]`` with
  eps = ``CLUTCH_EPS`` rad and the mechanical end stop as a spring of
  ``END_STOP_FACTOR`` times k_c2. With k_c1 = k_c2 it is the linear clutch of
  Model 2 until the end stop.
* Coulomb friction: ``F_c tanh(omega / COULOMB_EPS)``, the sign of the speed
  rounded over ``COULOMB_EPS`` rad/s (within 0.1 % of F_c above 4 COULOMB_EPS).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import casadi as ca

#: smoothing width of the backlash dead zone corners, rad
BACKLASH_EPS = 1e-3
#: smoothing width of the clutch spring's knees, rad
CLUTCH_EPS = 1e-3
#: stiffness of the clutch end stop relative to the stiff stage k_c2
END_STOP_FACTOR = 20.0
#: speed below which the quadratic air drag is rounded off, rad/s
DRAG_EPS = 0.05
#: speed over which the sign of the Coulomb friction is rounded off, rad/s
COULOMB_EPS = 0.1
#: longest age of a cog-wheel reading the reading model allows [s]: near standstill the
#: last complete cog interval is arbitrarily old, and the delay is rounded off to this
COG_DELAY_MAX = 0.25


def smooth_ramp(z, eps: float):
    """max(z, 0) rounded over a width ``eps``: (z + sqrt(z^2 + eps^2)) / 2."""
    return 0.5 * (z + ca.sqrt(z * z + eps * eps))


def coulomb_torque(speed, f_c, eps: float = COULOMB_EPS):
    """Coulomb friction torque [Nm] against ``speed`` [rad/s]: F_c tanh(omega / eps)."""
    return f_c * ca.tanh(speed / eps)


def dead_zone(x, half_width, eps: float = BACKLASH_EPS):
    """Smooth dead zone of (2.53): 0 inside |x| < half_width, x -+ half_width outside."""
    return smooth_ramp(x - half_width, eps) - smooth_ramp(-x - half_width, eps)


def dead_zone_contact(x, half_width, eps: float = BACKLASH_EPS):
    """Derivative of :func:`dead_zone`: 1 in contact, 0 in the gap (damping weight)."""
    a = (x - half_width) / ca.sqrt((x - half_width) ** 2 + eps * eps)
    b = (-x - half_width) / ca.sqrt((x + half_width) ** 2 + eps * eps)
    return 0.5 * (1 + a) + 0.5 * (1 + b)


def clutch_spring_torque(x, k_c1, k_c2, theta_c1, theta_c2, eps: float = CLUTCH_EPS):
    """Torque M_kc(x) of the two-stage clutch spring with end stop (2.47)-(2.48), Nm."""
    k_stop = END_STOP_FACTOR * k_c2
    knee1 = smooth_ramp(x - theta_c1, eps) - smooth_ramp(-x - theta_c1, eps)
    knee2 = smooth_ramp(x - theta_c2, eps) - smooth_ramp(-x - theta_c2, eps)
    return k_c1 * x + (k_c2 - k_c1) * knee1 + (k_stop - k_c2) * knee2


@dataclass(frozen=True)
class Inertia:
    """A rotating inertia with viscous friction, in its own angle coordinate.

    Equation: ``J * scale * omega_dot = sum of torques - b * scale * omega``.
    ``scale`` refers a physical inertia to another coordinate (e.g. the final
    drive J_f, defined on its output, seen on its input: scale = 1/i_f^2).
    """

    key: str                    # engine, transmission, final_drive, wheel
    J: str                      # parameter name of the inertia
    b: str | None               # parameter name of the viscous friction, or None
    speed_state: str            # state name of its speed
    description: str
    scale: float = 1.0
    coulomb: str | None = None  # parameter name of the Coulomb friction F_c [Nm], or None


@dataclass(frozen=True)
class Shaft:
    """A torsional spring-damper between inertias ``left`` and ``right``.

    The torsion is ``phi = theta_left / ratio_left - theta_right * ratio_right``
    (thesis convention: (2.22) has ratio_left = i_t i_f, (2.39) has
    ratio_right = i_t). The shaft torque M acts as ``-M / ratio_left`` on the
    left inertia and ``+M * ratio_right`` on the right one.
    """

    key: str                    # clutch, propeller_shaft, drive_shaft
    left: str
    right: str
    ratio_left: float
    ratio_right: float
    k: str
    c: str
    torsion_state: str
    description: str
    backlash: str | None = None                         # half-width parameter (2.53)
    clutch_spring: tuple[str, str, str, str] | None = None  # k_c1, k_c2, theta_c1, theta_c2

    def torque(self, phi, phi_dot, p: dict):
        """Shaft torque M [Nm] for torsion ``phi`` [rad] and its rate [rad/s]."""
        if self.clutch_spring is not None:
            k1, k2, t1, t2 = (p[n] for n in self.clutch_spring)
            spring = clutch_spring_torque(phi, k1, k2, t1, t2)
        else:
            spring = None
        if self.backlash is not None:
            a = p[self.backlash]
            contact = dead_zone_contact(phi, a)
            spring_bl = p[self.k] * dead_zone(phi, a)
            return spring_bl + p[self.c] * contact * phi_dot
        if spring is None:
            spring = p[self.k] * phi
        return spring + p[self.c] * phi_dot


@dataclass(frozen=True)
class SensorFilter:
    """First-order sensor filter 1 / (1 + alpha s) on a measured speed (3.6)."""

    output: str                 # which measured speed: transmission_speed, ...
    alpha: str                  # parameter name of the time constant, s
    state: str


def cog_interval(speed, cogs):
    """Time [s] one cog interval of a cog wheel with ``cogs`` cogs takes at ``speed`` [rad/s].

    An inductive cog-wheel sensor reports the mean speed over the last complete cog
    interval T = 2 pi / (cogs |omega|): the interval's midpoint lies T/2 before its
    end, and the end lies on average T/2 before the instant the reading is logged,
    so a reading is on average one interval T old. Plain arithmetic: works on floats
    and numpy arrays (infinite at standstill; see :func:`cog_reading_delay`).
    """
    return 2.0 * 3.141592653589793 / (cogs * abs(speed))


def cog_reading_delay(speed, cogs, max_delay: float = COG_DELAY_MAX):
    """Mean age [s] of a cog-wheel reading, :func:`cog_interval` rounded off at standstill.

    ``pitch / (omega^8 + w^8)^(1/8)`` with pitch = 2 pi / cogs and w = pitch /
    ``max_delay``: the cog interval at speed (within 0.02 % above 2 w), ``max_delay``
    at standstill, smooth in between (the estimator is gradient based). Works on
    CasADi symbols and on numpy arrays.
    """
    pitch = 2.0 * 3.141592653589793 / cogs
    w = pitch / max_delay
    s2 = speed * speed
    return pitch / (s2 * s2 * s2 * s2 + w ** 8) ** 0.125


@dataclass(frozen=True)
class RoadLoad:
    """Road load on the last inertia: the constant load l (4.2) plus, optionally,
    the quadratic air drag 0.5 c_w A_a rho_a r_w^3 omega^2 (2.52)."""

    load: str = "l"
    quadratic_drag: str | None = None      # parameter name of c_w, or None (linear drag in b)
    drag_factor: float = 0.0               # 0.5 A_a rho_a r_w^3, Nm s^2/rad^2 per unit c_w

    def torque(self, omega, p: dict):
        """Resisting torque [Nm] at wheel speed ``omega`` [rad/s]."""
        m = p[self.load]
        if self.quadratic_drag is not None:
            m = m + self.drag_factor * p[self.quadratic_drag] * omega * ca.sqrt(
                omega * omega + DRAG_EPS * DRAG_EPS)
        return m


@dataclass(frozen=True)
class CogWheelSensor:
    """An inductive cog-wheel speed sensor on a measured speed (its reading model).

    The reading is the mean speed over the last cog interval, on average one
    interval old (:func:`cog_interval`), so to first order
    ``reading = y - T(y) dy/dt`` with T = :func:`cog_reading_delay` and y the speed
    the sensor sees (after a sensor filter, if the output has one).
    """

    output: str                 # which measured speed: engine_speed, ...
    cogs: str                   # parameter name of the cogs per revolution


@dataclass(frozen=True)
class Output:
    """A measured speed: ``factor`` times the speed of inertia ``inertia``."""

    name: str                   # engine_speed, transmission_speed, wheel_speed
    inertia: str
    factor: float = 1.0


#: the measured speeds, in the order of every output vector
OUTPUT_ORDER = ("engine_speed", "transmission_speed", "wheel_speed")


@dataclass(frozen=True)
class Chain:
    """A driveline: inertias (engine first, wheel last), shafts, load, sensors."""

    inertias: tuple[Inertia, ...]
    shafts: tuple[Shaft, ...]
    load: RoadLoad
    outputs: tuple[Output, ...]
    sensors: tuple[SensorFilter, ...] = field(default_factory=tuple)
    cog_sensors: tuple[CogWheelSensor, ...] = field(default_factory=tuple)

    def inertia(self, key: str) -> Inertia:
        for j in self.inertias:
            if j.key == key:
                return j
        raise KeyError(key)

    def shaft(self, key: str) -> Shaft:
        for s in self.shafts:
            if s.key == key:
                return s
        raise KeyError(key)

    def with_shaft(self, key: str, **changes) -> Chain:
        """A copy with shaft ``key`` changed."""
        return replace(self, shafts=tuple(replace(s, **changes) if s.key == key else s
                                          for s in self.shafts))

    @property
    def state_names(self) -> list[str]:
        """Torsions in chain order, then speeds in chain order, then sensor states."""
        return ([s.torsion_state for s in self.shafts]
                + [j.speed_state for j in self.inertias]
                + [f.state for f in self.sensors])

    def rhs(self, x, u, p: dict):
        """Right-hand side dx/dt of the chain (list of CasADi expressions)."""
        n_s = len(self.shafts)
        speeds = {j.key: x[n_s + n] for n, j in enumerate(self.inertias)}
        torques = {j.key: 0 for j in self.inertias}
        torques[self.inertias[0].key] = u
        dx = []
        for n, s in enumerate(self.shafts):
            phi = x[n]
            phi_dot = speeds[s.left] / s.ratio_left - speeds[s.right] * s.ratio_right
            m = s.torque(phi, phi_dot, p)
            torques[s.left] = torques[s.left] - m / s.ratio_left
            torques[s.right] = torques[s.right] + m * s.ratio_right
            dx.append(phi_dot)
        last = self.inertias[-1].key
        torques[last] = torques[last] - self.load.torque(speeds[last], p)
        for j in self.inertias:
            tq = torques[j.key]
            if j.b is not None:
                tq = tq - p[j.b] * j.scale * speeds[j.key]
            if j.coulomb is not None:
                tq = tq - coulomb_torque(speeds[j.key], p[j.coulomb])
            dx.append(tq / (p[j.J] * j.scale))
        raw = self.raw_outputs(x)
        for n, f in enumerate(self.sensors):
            y_f = x[n_s + len(self.inertias) + n]
            dx.append((raw[f.output] - y_f) / p[f.alpha])
        return dx

    def raw_outputs(self, x) -> dict:
        """Speeds as they are at the sensors, before sensor dynamics."""
        n_s = len(self.shafts)
        index = {j.key: n_s + n for n, j in enumerate(self.inertias)}
        return {o.name: x[index[o.inertia]] * o.factor for o in self.outputs}

    def measured_outputs(self, x) -> list:
        """Engine, transmission and wheel speed as measured (after sensor filters)."""
        raw = self.raw_outputs(x)
        base = len(self.shafts) + len(self.inertias)
        for n, f in enumerate(self.sensors):
            raw[f.output] = x[base + n]
        return [raw[name] for name in OUTPUT_ORDER]

    def readings(self, x, dx, p: dict, reference: dict | None = None) -> list:
        """The speeds as cog-wheel sensors read them: ``y - T(y) dy/dt`` per output.

        ``dx`` is the right-hand side at ``x`` (the outputs are linear in the state,
        so dy/dt is the same combination of ``dx``). Each :class:`CogWheelSensor`
        delays its output by T = :func:`cog_reading_delay` with its cogs parameter;
        when the data's time stamps were already moved back by the cog interval of
        ``reference[output]`` cogs, only the difference of the two delays is left.
        Outputs without a cog-wheel sensor are read as they are.
        """
        y = self.measured_outputs(x)
        dy = self.measured_outputs(dx)
        ref = dict(reference or {})
        sensor = {s.output: s.cogs for s in self.cog_sensors}
        out = []
        for name, yi, dyi in zip(OUTPUT_ORDER, y, dy, strict=True):
            if name not in sensor:
                out.append(yi)
                continue
            delay = cog_reading_delay(yi, p[sensor[name]])
            if ref.get(name):
                delay = delay - cog_reading_delay(yi, float(ref[name]))
            out.append(yi - delay * dyi)
        return out
