"""One log's multiple-shooting problem: its grid of shooting intervals, integrator, start
values and scaling, and the decision vector's symbols."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import InputError
from ..models import DrivelineModel
from ..simulate import discrete_step
from .dataset import Dataset
from .metrics import channel_weights
from .options import FitOptions
from .parameters import FreeParameters
from .start import default_substeps, initial_states_from_data, load_guess, state_scales

#: the most threads the default takes, one per core: the rest of a fit (IPOPT, the linear
#: solves) runs in one thread, so more would mostly wait
MAX_INTERVAL_THREADS = 4


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:              # not on Linux
        return os.cpu_count() or 1


def worker_threads(workers: int) -> int:
    """Threads for each of ``workers`` worker processes that run fits at once: the cores
    shared out (1 when the workers fill them), at most :data:`MAX_INTERVAL_THREADS`."""
    return max(1, min(available_cores() // max(1, int(workers)), MAX_INTERVAL_THREADS))


def _default_interval_threads() -> int:
    """``DRVID_THREADS`` if set, else one per core (at most :data:`MAX_INTERVAL_THREADS`)."""
    setting = os.environ.get("DRVID_THREADS", "").strip()
    if setting.isdigit() and int(setting) >= 1:
        return int(setting)
    return worker_threads(1)


_interval_threads = _default_interval_threads()


def interval_threads() -> int:
    """How many threads evaluate the shooting intervals of the NLPs built from now on."""
    return _interval_threads


def set_interval_threads(n: int) -> None:
    """Evaluate the shooting intervals of NLPs built from now on in ``n`` threads: the
    worker processes of diagnose and fit-batch set :func:`worker_threads` (1 when they
    fill the cores)."""
    global _interval_threads
    _interval_threads = max(1, int(n))


def map_intervals(fn: ca.Function, n_intervals: int,
                  native: tuple[ca.Function, np.ndarray] | None = None) -> Callable[..., Any]:
    """``fn`` mapped over ``n_intervals`` shooting intervals, split over
    :func:`interval_threads` threads. Each interval is evaluated alone, so the result
    does not depend on the number of threads.

    ``native``, ``fn`` compiled (:func:`~.native.native_functions`): that function
    mapped instead, its constants passed to every interval (the same result)."""
    if native is None:
        return _mapped(fn, n_intervals)
    key = (id(native[0]), n_intervals, _interval_threads)
    with _mapped_lock:
        hit = _mapped_native.pop(key, None)
        if hit is None:
            # a compiled function serves every fit of its structure: its map over as
            # many intervals is built once (CasADi's map: 10-100 ms over 10 000 intervals)
            hit = (native[0], _mapped(native[0], n_intervals))
        _mapped_native[key] = hit                  # the most recently used last
        while len(_mapped_native) > MAPPED_NATIVE_KEPT:
            _mapped_native.pop(next(iter(_mapped_native)))
    mapped = hit[1]
    constants = ca.DM(native[1])
    return lambda *args: mapped(*args, constants)


def _mapped(f: ca.Function, n_intervals: int) -> ca.Function:
    if _interval_threads > 1 and n_intervals > 1:
        return f.map(n_intervals, "thread", min(_interval_threads, n_intervals))
    return f.map(n_intervals, "serial")


#: mapped compiled functions kept: (id of the compiled function, intervals, threads) ->
#: (the function, kept so that its id is not reused while it is a key; its map)
_mapped_native: dict[tuple[int, int, int], tuple[ca.Function, ca.Function]] = {}
MAPPED_NATIVE_KEPT = 64
_mapped_lock = threading.Lock()


#: length of a shooting interval unless FitOptions.samples_per_node says [s]
NODE_SPACING_S = 0.05


@dataclass(frozen=True)
class ShootingLog:
    """One log's multiple-shooting problem.

    Attributes
    ----------
    model
        The log's model (its gear's ratios).
    data
        The samples used: K M + 1 (the fewer than M after the last node dropped).
    step
        F, one grid step of the model (x_k, u_k, u_{k+1}, p) -> x_{k+1} (Euler (3.1) or
        RK4, with sub-steps).
    interval
        M grid steps: (x, u[0..M], p) -> (x_end, readings at the M start-of-step states,
        those states) (:func:`interval_function`).
    reading
        h, the speed readings [rad/s] of a state (x, u, p), after sensor dynamics.
    samples_per_node, n_intervals, substeps
        M grid steps per shooting interval, K intervals, integrator sub-steps per step.
    state_scale
        Typical size of each state (its unit): the node states enter w divided by it.
    load_guess, load_scale
        Start value and scale of the load l_d [Nm].
    p_start
        The model's parameter vector at the start values, the load guess last.
    node_start
        (K + 1, n) guess of the node states (each state's unit).
    inputs
        (M + 1, K) input u = M_m - M_fr:m over each interval [Nm].
    output_weight
        (3, 1) square roots of the weights of (3.2), 0 on a speed the log lacks.
    """

    model: DrivelineModel
    data: Dataset
    step: ca.Function
    interval: ca.Function
    reading: ca.Function
    samples_per_node: int
    n_intervals: int
    substeps: int
    state_scale: np.ndarray
    load_guess: float
    load_scale: float
    p_start: np.ndarray
    node_start: np.ndarray
    inputs: np.ndarray
    output_weight: np.ndarray

    @property
    def n_states(self) -> int:
        return self.model.n_states


def shooting_log(model: DrivelineModel, ds: Dataset, params: FreeParameters,
                 opts: FitOptions, d: int) -> ShootingLog:
    """The multiple-shooting problem of log ``d`` (``ds``, ``model``) with ``opts``.

    Raises
    ------
    InputError
        The log is too short for two shooting intervals.
    """
    N = len(ds.t)
    if N < 10:
        raise InputError(f"{ds.name}: only {N} samples to fit")
    p_start = params.start_vector(model)
    if opts.fixed_loads is not None:
        l_guess = float(opts.fixed_loads[d])
    else:
        l_guess = load_guess(model, ds, p_start)
    p_start[-1] = l_guess
    if opts.initial_states is not None and opts.initial_states[d] is not None:
        X0 = np.asarray(opts.initial_states[d], dtype=float)
    else:
        X0 = initial_states_from_data(model, ds, p_start)
    sub = opts.substeps or default_substeps(model, p_start, ds.dt, opts.discretisation, X0[0])
    M = opts.samples_per_node or max(1, int(round(NODE_SPACING_S / ds.dt)))
    K = (N - 1) // M                     # shooting intervals of M grid steps
    if K < 2:
        raise InputError(f"{ds.name}: too short for {M} samples per shooting interval")
    n_used = K * M + 1                   # samples used (drops < M at the end)
    step = discrete_step(model, opts.discretisation, ds.dt, sub)
    reading = model.reading_function(ds.cog_shift) if model.has_cog_sensors else model.h
    weight = np.sqrt(channel_weights(model.i_t, model.i_f, ds.present)).reshape(3, 1)
    return ShootingLog(
        model=model, data=ds.head(n_used), step=step,
        interval=interval_function(model, step, M, reading), reading=reading,
        samples_per_node=M, n_intervals=K, substeps=sub, state_scale=state_scales(X0),
        load_guess=l_guess, load_scale=max(1000.0, abs(l_guess)), p_start=p_start,
        node_start=X0[:n_used:M],
        inputs=np.stack([ds.u[j * M: j * M + M + 1] for j in range(K)], axis=1),
        output_weight=weight)


def interval_function(model: DrivelineModel, F: ca.Function, M: int,
                      h: ca.Function | None = None) -> ca.Function:
    """M grid steps of ``F`` as one shooting interval: (x, u[0..M], p) ->
    (x_end, readings ``h`` (default the model's) at the M start-of-step states, those
    states)."""
    h = h if h is not None else model.h
    x = ca.SX.sym("x", model.n_states)
    useg = ca.SX.sym("u", M + 1)
    p = ca.SX.sym("p", len(model.param_names))
    xk, ys, xs = x, [], []
    for s in range(M):
        xs.append(xk)
        ys.append(h(xk, useg[s], p))
        xk = F(xk, useg[s], useg[s + 1], p)
    return ca.Function("interval", [x, useg, p], [xk, ca.horzcat(*ys), ca.horzcat(*xs)])


@dataclass(frozen=True)
class Unknowns:
    """The decision vector w as CasADi symbols (its layout: :class:`~.layout.NlpLayout`).

    ``theta`` the scaled free parameters; per log, ``nodes`` its scaled node states
    (n, K + 1) and ``loads`` its scaled load (None when the load is fixed).
    """

    decision: ca.MX                    # w
    theta: ca.MX
    nodes: tuple[ca.MX, ...]
    loads: tuple[ca.MX | None, ...]


def unknowns(theta: ca.MX, logs: Sequence[ShootingLog], with_load: bool) -> Unknowns:
    """The symbols of w: theta, then per log its nodes and (``with_load``) its load."""
    parts, nodes, loads = [theta], [], []
    for d, log in enumerate(logs):
        X = ca.MX.sym(f"X{d}", log.n_states, log.n_intervals + 1)
        nodes.append(X)
        parts.append(ca.vec(X))
        loads.append(ca.MX.sym(f"l{d}") if with_load else None)
        if with_load:
            parts.append(loads[-1])
    return Unknowns(ca.vertcat(*parts), theta, tuple(nodes), tuple(loads))


def start_and_bounds(theta_start: np.ndarray, theta_lower: np.ndarray,
                     theta_upper: np.ndarray, logs: Sequence[ShootingLog],
                     with_load: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start, lower and upper bounds of w (node states and loads unbounded)."""
    w0, lbw, ubw = [theta_start], [theta_lower], [theta_upper]
    for log in logs:
        nodes = (log.node_start / log.state_scale).ravel()
        w0.append(nodes)
        lbw.append(np.full(nodes.size, -np.inf))
        ubw.append(np.full(nodes.size, np.inf))
        if with_load:
            w0.append([log.load_guess / log.load_scale])
            lbw.append([-np.inf])
            ubw.append([np.inf])
    return (np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in w0]),
            np.concatenate([np.ravel(a) for a in lbw]),
            np.concatenate([np.ravel(a) for a in ubw]))
