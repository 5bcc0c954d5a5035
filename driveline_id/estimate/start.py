"""Start values of a fit: node states from the data, the load, the split parameters'
physical values, and the integrator's sub-steps."""

from __future__ import annotations

import numpy as np

from ..models import DrivelineModel
from ..simulate import stable_substeps
from ..vehicle import Vehicle
from .dataset import Dataset

#: Euler's global error is O(h) (3.1): sub-steps make its step at most this long [s],
#: the 1 kHz the thesis used
EULER_MAX_STEP = 1e-3


def initial_states_from_data(model: DrivelineModel, ds: Dataset, p: np.ndarray) -> np.ndarray:
    """Node-state guess (N, n): speeds from the measurements, torsions quasi-static."""
    names = model.state_names
    N = len(ds.t)
    X = np.zeros((N, model.n_states))
    ym, yt, yw = ds.y[:, 0], ds.y[:, 1], ds.y[:, 2]
    if not np.isfinite(yt).any():
        yt = ym / model.i_t                  # a log without transmission speed
    # the transmission shaft from the engine speed: the transmission sensor lags (3.6)
    # and a lagged guess would start the clutch far from continuity
    speeds = {"theta_m_dot": ym, "theta_t_dot": ym / model.i_t, "theta_p_dot": ym / model.i_t,
              "theta_w_dot": yw, "transmission_sensor": yt}
    for k, n in enumerate(names):
        if n in speeds:
            X[:, k] = speeds[n]
    # torsions quasi-static: each shaft's torque from the torque balance of the
    # inertias between it and the road, inverted through its spring
    vals = model.values_from_vector(p)
    chain = model.chain
    n_s = len(chain.shafts)
    inertia_speed = {j.key: X[:, n_s + q] for q, j in enumerate(chain.inertias)}
    torque_out = np.full(N, vals["l"])        # torque the last inertia passes to the road
    for q in range(len(chain.inertias) - 1, 0, -1):
        inertia = chain.inertias[q]
        speed = inertia_speed[inertia.key]
        acc = np.gradient(speed, ds.t) if N > 2 else np.zeros(N)
        damping = vals[inertia.b] * inertia.scale if inertia.b else 0.0
        shaft_in = chain.shafts[q - 1]       # the shaft that drives inertia q
        m_in = (vals[inertia.J] * inertia.scale * acc + damping * speed + torque_out) \
            / shaft_in.ratio_right
        X[:, q - 1] = _invert_spring(shaft_in, m_in, vals)
        torque_out = m_in / shaft_in.ratio_left
    return X


def _invert_spring(shaft, torque: np.ndarray, vals: dict) -> np.ndarray:
    """Torsion [rad] at which ``shaft`` carries ``torque`` [Nm] statically."""
    from ..models.components import clutch_spring_torque
    if shaft.clutch_spring is not None:
        k1, k2, t1, t2 = (vals[n] for n in shaft.clutch_spring)
        x = np.linspace(-1.2 * t2, 1.2 * t2, 4001)
        m = np.asarray(clutch_spring_torque(x, k1, k2, t1, t2), dtype=float).ravel()
        return np.interp(torque, m, x)
    phi = torque / vals[shaft.k]
    if shaft.backlash is not None:
        phi = phi + vals[shaft.backlash] * np.tanh(torque / 20.0)
    return phi


def state_scales(X0: np.ndarray) -> np.ndarray:
    """Typical size of each state (its largest magnitude in the guess ``X0``, at least
    0.01 in its unit): the node states enter the NLP divided by it."""
    return np.maximum(np.max(np.abs(X0), axis=0), 1e-2)


def load_guess(model: DrivelineModel, ds: Dataset, p: np.ndarray) -> float:
    """Load from the rigid driveline (6.36): (J1 i + J2/i) w' = u - (b1 i + b2/i) w - l/i,
    averaged over the log (an initial guess only) [Nm]."""
    i = model.i_t * model.i_f
    wheel_speed = ds.y[:, 2]
    wheel_acc = np.gradient(wheel_speed, ds.t)
    vals = model.values_from_vector(p)
    clutch = model.structure["clutch"]
    J1 = vals.get("J1", 4.0) + (vals.get("J2", 0.0) / model.i_t**2 if clutch else 0.0)
    J2 = vals.get("J3", vals.get("J2", 7000.0)) if clutch else vals["J2"]
    b1 = vals.get("b1", vals.get("b2", 0.0) / model.i_t**2 if clutch else 0.4)
    b2 = vals.get("b3", vals.get("b2", 200.0)) if clutch else vals["b2"]
    lhs = ds.u - (J1 * i + J2 / i) * wheel_acc - (b1 * i + b2 / i) * wheel_speed
    return float(np.mean(lhs) * i)


def split_start_values(veh: Vehicle, prop: bool) -> dict[str, float]:
    """Start values of the gear-independent parts of a joint multi-gear fit, from the
    vehicle's physical set (``prop``: the model has a propeller shaft of its own)."""
    ph, i_f = veh.physical, veh.i_f
    j_out = ph["J_t2"] + (0.0 if prop else ph["J_f"] / i_f**2)
    b_out = ph["b_t2"] + (0.0 if prop else ph["b_f"] / i_f**2)
    return {"J_in": ph["J_m"] + ph["J_t1"], "J_out": j_out, "J_t1": ph["J_t1"],
            "b_in": ph["b_t1"], "b_out": b_out, "b_t1": ph["b_t1"]}


def default_substeps(model: DrivelineModel, p: np.ndarray, h: float, method: str,
                     x0: np.ndarray | None = None) -> int:
    """Sub-steps per grid interval: enough for stability, and for Euler also for accuracy."""
    n = stable_substeps(model, p, h, method, x0)
    if method == "euler":
        n = max(n, int(np.ceil(h / EULER_MAX_STEP - 1e-9)))
    return n
