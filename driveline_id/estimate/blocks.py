"""The NLP with derivatives assembled from per-interval blocks.

Each shooting interval depends only on its node state, the free parameters and the
log's load, so the constraint Jacobian and the Gauss-Newton Hessian (J_r^T J_r of the
weighted residuals of (3.2)) are built from small dense blocks that one SX function
computes per interval, ``map``-ped over the intervals, and placed at known positions
(:class:`~.layout.NlpLayout`): no sparsity detection over the whole NLP, which grows
faster than the log length. With ``curvature`` the Lagrangian also gets the exact second
derivative of the continuity constraints in the node states (parameters and loads
frozen), block diagonal: it stops the Gauss-Newton 2-cycles at the knees of backlash and
clutch springs.

The Jacobian's forward sweeps give the residuals' interval Jacobians J_r and the
residuals r too. The solver asks for the constraint Jacobian, the cost's gradient and
the Hessian at each new iterate; one sweep serves all three (:class:`_Sweeps`): the
gradient J_r^T r / N and the Gauss-Newton blocks J_r^T J_r / N are formed with numpy on
CasADi's buffers. Separate sweeps for the Hessian and the gradient cost 2.7 times the
Jacobian's SX instructions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .layout import LogSlots, NlpLayout
from .parameters import FreeParameters
from .shooting import MAP_PARALLELIZATION, MAP_THREADS, ShootingLog, Unknowns


@dataclass(frozen=True)
class _IntervalFunctions:
    """SX functions of one log's shooting interval and of its final node.

    The interval's local variables v are (node state x_k, theta[, scaled load]), V of
    them; each function takes (x_k, u[0..M], y (3, M), theta, load) and:
    ``evaluate`` -> (x_{k+1} scaled, weighted residuals); ``jacobian`` -> (x_{k+1},
    -dx_{k+1}/dv dense, column-major; ``jac_mask`` its structural nonzeros; the weighted
    residuals' Jacobian dr/dv (3M, V) dense, column-major; the weighted residuals): the
    values its sweeps compute anyway, from which the cost's gradient J_r^T r and the
    Gauss-Newton block J_r^T J_r follow without simulating the interval again;
    ``curvature`` (also lambda_k; None without curvature) -> the continuity
    constraints' block (V, V), nonzero in its (x_k, x_k) corner. ``final`` (x_K, theta,
    load) -> (squared residual, gradient) of the last node, ``final_hessian`` (also
    lambda_f) its Gauss-Newton block.
    """

    evaluate: ca.Function
    jacobian: ca.Function
    jac_mask: np.ndarray
    curvature: ca.Function | None
    final: ca.Function
    final_hessian: ca.Function
    n_local: int
    n_residuals: int


def _interval_functions(log: ShootingLog, params: FreeParameters, has_load: bool,
                        n_total: int, curvature: bool) -> _IntervalFunctions:
    """The per-interval SX blocks of ``log`` (cost per sample: divided by ``n_total``)."""
    n, M, n_theta = log.n_states, log.samples_per_node, params.n_theta
    # the model's parameter vector from (theta, scaled load), evaluated on SX symbols
    # below (affine but for parameters estimated through their reciprocal)
    l_s = ca.MX.sym("l")
    load = l_s * log.load_scale if has_load else ca.MX(log.load_guess)
    p_of_theta = ca.Function("p_of_theta", [params.symbol, l_s],
                             [params.lumped_vector(log.model, load)])
    xs = ca.SX.sym("xs", n)
    useg = ca.SX.sym("u", M + 1)
    yseg = ca.SX.sym("y", 3, M)
    theta = ca.SX.sym("th", n_theta)
    load_s = ca.SX.sym("ls")
    lam = ca.SX.sym("lam", n)
    lam_f = ca.SX.sym("lf")
    p = p_of_theta(theta, load_s)
    xk = ca.DM(log.state_scale) * xs
    ys = []
    for k in range(M):
        ys.append(log.reading(xk, useg[k], p))
        xk = log.step(xk, useg[k], useg[k + 1], p)
    xnext = xk / ca.DM(log.state_scale)
    weight = ca.DM(log.output_weight)
    r = ca.vec((yseg - ca.horzcat(*ys)) * ca.repmat(weight, 1, M))
    v = ca.vertcat(xs, theta, load_s) if has_load else ca.vertcat(xs, theta)
    V = v.shape[0]
    # one set of forward sweeps for both: the residuals' Jacobian is a by-product
    J_all = ca.jacobian(ca.vertcat(xnext, r), v)
    Jg, Jr = J_all[:n, :], J_all[n:, :]
    args = [xs, useg, yseg, theta, load_s]
    curvature_fn = None
    if curvature:
        Cxx = -ca.hessian(ca.dot(lam, xnext), xs)[0]
        curvature_fn = ca.Function("interval_curvature", [*args, lam],
                                   [ca.vec(ca.densify(ca.diagcat(Cxx, ca.SX(V - n, V - n))))])
    final, final_hessian = _final_node_functions(log, p, theta, load_s, lam_f, has_load,
                                                 n_total)
    return _IntervalFunctions(
        evaluate=ca.Function("interval_eval", args, [xnext, r]),
        jacobian=ca.Function("interval_jac", args, [xnext, ca.vec(ca.densify(-Jg)),
                                                     ca.vec(ca.densify(Jr)), r]),
        jac_mask=(ca.DM.ones(Jg.sparsity()).full() != 0).ravel(order="F"),
        curvature=curvature_fn,
        final=final, final_hessian=final_hessian, n_local=V, n_residuals=r.shape[0])


def _final_node_functions(log: ShootingLog, p: ca.SX, theta: ca.SX, load_s: ca.SX,
                          lam_f: ca.SX, has_load: bool, n_total: int
                          ) -> tuple[ca.Function, ca.Function]:
    """The final node's own residual: (squared residual, gradient) and its Hessian."""
    n, K, M = log.n_states, log.n_intervals, log.samples_per_node
    xK = ca.SX.sym("xK", n)
    rK = (ca.DM(np.nan_to_num(log.data.y[K * M]))
          - log.reading(ca.DM(log.state_scale) * xK, float(log.data.u[K * M]), p)) \
        * ca.DM(log.output_weight)
    vK = ca.vertcat(xK, theta, load_s) if has_load else ca.vertcat(xK, theta)
    JK = ca.jacobian(rK, vK)
    final = ca.Function("final_node", [xK, theta, load_s],
                        [ca.dot(rK, rK), ca.mtimes(JK.T, rK) / n_total])
    final_hessian = ca.Function("final_node_hess", [xK, theta, load_s, lam_f],
                                [ca.vec(lam_f * ca.mtimes(JK.T, JK) / n_total)])
    return final, final_hessian


@dataclass(frozen=True)
class _MappedBlocks:
    """One log's interval blocks evaluated on the NLP's MX symbols, mapped over its K
    intervals (one column per interval), and its final node's."""

    continuity: ca.MX        # g of the log
    cost: ca.MX              # its term of the objective (cost (3.2) per sample / 2)
    jac_continuity: ca.MX    # the same g, from the Jacobian's mapped call
    jacobian: ca.MX          # (n V, K)
    residual_jacobian: ca.MX  # (3M V, K): dr/dv of each interval
    residuals: ca.MX         # (3M, K): the weighted residuals, from the same call
    gradient: ca.MX          # (V, K) symbol: J_r^T r / N, formed outside
    sweep_cost: ca.MX        # symbol: the log's 0.5 |r|^2 / N, formed outside
    grad_cost: ca.MX         # the log's term of the objective, with the final node's
    hessian: ca.MX           # (V V, K): gauss_newton plus the curvature, if any
    gauss_newton: ca.MX      # (V V, K) symbol: lam_f J_r^T J_r / N, formed outside
    final_gradient: ca.MX    # (V,)
    final_hessian: ca.MX     # (V V,)
    multipliers: ca.MX       # the log's constraint multipliers (n, K)


def _mapped_blocks(fns: _IntervalFunctions, log: ShootingLog, nodes: ca.MX,
                   load: ca.MX | None, theta: ca.MX, lam_f: ca.MX, d: int,
                   n_total: int) -> _MappedBlocks:
    K, M = log.n_intervals, log.samples_per_node
    V = fns.n_local
    load_arg = load if load is not None else ca.MX(0.0)
    U = ca.DM(log.inputs)
    # columns kM..kM+M-1 belong to interval k; a missing speed has weight 0
    Y = ca.DM(np.nan_to_num(log.data.y[:K * M]).T)
    args = (nodes[:, :-1], U, Y, theta, load_arg)
    Xn, R = fns.evaluate.map(K, MAP_PARALLELIZATION, MAP_THREADS)(*args)
    final_sq, final_grad = fns.final(nodes[:, -1], theta, load_arg)
    final_hess = fns.final_hessian(nodes[:, -1], theta, load_arg, lam_f)
    Xn_jac, jac, jac_r, R_jac = fns.jacobian.map(K, MAP_PARALLELIZATION, MAP_THREADS)(*args)
    grad = ca.MX.sym(f"grad{d}", V, K)
    sweep_cost = ca.MX.sym(f"cost{d}")
    lam_d = ca.MX.sym(f"lam{d}", log.n_states, K)
    gauss_newton = ca.MX.sym(f"gn{d}", V * V, K)
    hess = gauss_newton
    if fns.curvature is not None:
        hess = hess + fns.curvature.map(K, MAP_PARALLELIZATION, MAP_THREADS)(*args, lam_d)
    return _MappedBlocks(ca.vec(nodes[:, 1:] - Xn), 0.5 * (ca.sumsqr(R) + final_sq) / n_total,
                         ca.vec(nodes[:, 1:] - Xn_jac), jac, jac_r, R_jac, grad,
                         sweep_cost, sweep_cost + 0.5 * final_sq / n_total,
                         hess, gauss_newton, final_grad, final_hess, lam_d)


def _local_index(slots: LogSlots, n_theta: int, V: int) -> np.ndarray:
    """(K, V): the position in w of each local variable of each interval."""
    n, K = slots.n_states, slots.n_intervals
    ks = np.arange(K)
    loc = np.empty((K, V), dtype=np.int64)
    loc[:, :n] = slots.nodes.start + n * ks[:, None] + np.arange(n)[None, :]
    loc[:, n:n + n_theta] = np.arange(n_theta)[None, :]
    if slots.load is not None:
        loc[:, -1] = slots.load
    return loc


class _Derivatives:
    """The nonzeros of the NLP's constraint Jacobian, objective gradient and Lagrangian
    Hessian (upper triangle), gathered log by log with their positions in (g, w)."""

    def __init__(self, n_theta: int) -> None:
        self.n_theta = n_theta
        self.jac_vals: list = []
        self.jac_rows: list = []
        self.jac_cols: list = []
        self.hes_vals: list = []
        self.hes_rows: list = []
        self.hes_cols: list = []
        self.hes_theta = ca.MX.zeros(n_theta * n_theta, 1)   # summed over all intervals
        self.grad_theta = ca.MX.zeros(n_theta, 1)
        self.grad_parts: list[tuple[int, ca.MX]] = []

    def add_jacobian(self, blocks: _MappedBlocks, slots: LogSlots, loc: np.ndarray,
                     jac_mask: np.ndarray, V: int) -> None:
        """-dx_{k+1}/dv of each interval (its structural nonzeros), identity at k+1."""
        n, K, row0 = slots.n_states, slots.n_intervals, slots.rows.start
        ks = np.arange(K)
        ii, jj = np.meshgrid(np.arange(n), np.arange(V), indexing="ij")
        ii, jj = ii.ravel(order="F"), jj.ravel(order="F")
        rows = row0 + n * ks[:, None] + ii[None, jac_mask]
        cols = loc[:, jj[jac_mask]]
        jsel = (np.arange(K)[:, None] * (n * V) + np.flatnonzero(jac_mask)[None, :]).ravel()
        self.jac_vals.append(ca.vec(blocks.jacobian)[jsel.tolist()])
        self.jac_rows.append(rows.ravel())
        self.jac_cols.append(cols.ravel())
        self.jac_vals.append(ca.MX(np.ones(n * K)))
        self.jac_rows.append((row0 + n * ks[:, None] + np.arange(n)[None, :]).ravel())
        self.jac_cols.append((slots.nodes.start + n * (ks[:, None] + 1)
                              + np.arange(n)[None, :]).ravel())

    def add_gradient(self, blocks: _MappedBlocks, slots: LogSlots, V: int) -> None:
        """Node entries are unique; parameter and load entries are summed."""
        n, n_theta = slots.n_states, self.n_theta
        grad, grad_final = blocks.gradient, blocks.final_gradient
        self.grad_theta = (self.grad_theta + ca.sum2(grad[n:n + n_theta, :])
                           + grad_final[n:n + n_theta])
        grad_load = [ca.sum2(grad[V - 1, :]) + grad_final[V - 1]] if slots.load is not None else []
        nodes = ca.vertcat(ca.vec(grad[:n, :]), grad_final[:n], *grad_load)
        self.grad_parts.append((slots.nodes.start, nodes))

    def add_hessian(self, blocks: _MappedBlocks, slots: LogSlots, loc: np.ndarray,
                    V: int) -> None:
        """Upper triangle in global order: entries that touch node states are unique per
        interval, parameter/load entries are summed over the intervals."""
        n, K, n_theta = slots.n_states, slots.n_intervals, self.n_theta
        local_row, local_col = np.meshgrid(np.arange(V), np.arange(V), indexing="ij")
        local_row, local_col = local_row.ravel(order="F"), local_col.ravel(order="F")
        touch_x = (local_row < n) | (local_col < n)
        w_row, w_col = loc[:, local_row], loc[:, local_col]
        keep = touch_x[None, :] & (w_row <= w_col)
        sel = np.flatnonzero(keep.ravel())
        self._add_hess(ca.vec(blocks.hessian)[sel.tolist()], w_row.ravel()[sel],
                       w_col.ravel()[sel])
        # final node block
        loc_final = np.concatenate([slots.node(K).start + np.arange(n), np.arange(n_theta),
                                    [slots.load] if slots.load is not None else []]
                                   ).astype(np.int64)
        fin_row, fin_col = loc_final[local_row], loc_final[local_col]
        keep_final = touch_x & (fin_row <= fin_col)
        self._add_hess(blocks.final_hessian[np.flatnonzero(keep_final).tolist()],
                       fin_row[keep_final], fin_col[keep_final])
        # parameter/load blocks (local indices >= n), summed
        par_idx = [q for q in range(len(local_row)) if not touch_x[q]]
        Hpar = ca.sum2(blocks.hessian[par_idx, :]) + blocks.final_hessian[par_idx]
        for q_pos, q in enumerate(par_idx):
            a, b = local_row[q], local_col[q]
            if a < n + n_theta and b < n + n_theta:
                i_theta, j_theta = (a - n, b - n)
                if i_theta <= j_theta:
                    self.hes_theta[i_theta + n_theta * j_theta] += Hpar[q_pos]
            else:
                row = (a - n) if a < n + n_theta else slots.load
                col = (b - n) if b < n + n_theta else slots.load
                if row <= col:
                    self._add_hess(Hpar[q_pos], np.array([row]), np.array([col]))

    def _add_hess(self, vals, rows: np.ndarray, cols: np.ndarray) -> None:
        self.hes_vals.append(vals)
        self.hes_rows.append(rows)
        self.hes_cols.append(cols)

    def hessian(self, n_w: int) -> ca.MX:
        """The Lagrangian's Hessian (upper triangle), the theta block last."""
        n_theta = self.n_theta
        ta, tb = np.meshgrid(np.arange(n_theta), np.arange(n_theta), indexing="ij")
        ta, tb = ta.ravel(order="F"), tb.ravel(order="F")
        up = np.flatnonzero(ta <= tb)
        if n_theta:
            self._add_hess(self.hes_theta[up.tolist()], ta[up], tb[up])
        return _assemble(self.hes_vals, self.hes_rows, self.hes_cols, n_w, n_w)

    def gradient(self) -> ca.MX:
        pieces, pos = [self.grad_theta], self.n_theta
        for x_off, part in self.grad_parts:
            assert x_off == pos
            pieces.append(part)
            pos += part.shape[0]
        return ca.vertcat(*pieces)

    def jacobian(self, n_g: int, n_w: int) -> ca.MX:
        return _assemble(self.jac_vals, self.jac_rows, self.jac_cols, n_g, n_w)


def block_nlp(unknowns: Unknowns, params: FreeParameters, logs: Sequence[ShootingLog],
              layout: NlpLayout, n_total: int, curvature: bool) -> tuple[dict, dict]:
    """The NLP (x, f, g) and its derivative functions (``jac_g``, ``grad_f``,
    ``hess_lag``), the objective cost (3.2) over ``n_total`` samples (module docstring)."""
    lam_f = ca.MX.sym("lam_f")
    deriv = _Derivatives(params.n_theta)
    g_parts, f_terms, lam_g_all, g_jac_parts, f_grad_terms = [], [], [], [], []
    sweep_outputs, gradients, costs, gauss_newton, shapes = [], [], [], [], []
    for d, (log, slots) in enumerate(zip(logs, layout.logs, strict=True)):
        fns = _interval_functions(log, params, slots.load is not None, n_total, curvature)
        blocks = _mapped_blocks(fns, log, unknowns.nodes[d], unknowns.loads[d],
                                unknowns.theta, lam_f, d, n_total)
        g_parts.append(blocks.continuity)
        f_terms.append(blocks.cost)
        g_jac_parts.append(blocks.jac_continuity)
        f_grad_terms.append(blocks.grad_cost)
        sweep_outputs += [blocks.residual_jacobian, blocks.residuals]
        gradients.append(blocks.gradient)
        costs.append(blocks.sweep_cost)
        gauss_newton.append(blocks.gauss_newton)
        shapes.append((fns.n_residuals, fns.n_local))
        loc = _local_index(slots, params.n_theta, fns.n_local)
        deriv.add_jacobian(blocks, slots, loc, fns.jac_mask, fns.n_local)
        deriv.add_gradient(blocks, slots, fns.n_local)
        deriv.add_hessian(blocks, slots, loc, fns.n_local)
        lam_g_all.append(blocks.multipliers)
    decision = unknowns.decision
    n_w = decision.shape[0]
    g = ca.vertcat(*g_parts)
    f = sum(f_terms[1:], f_terms[0])
    pp = ca.MX.sym("pp", 0)
    J = deriv.jacobian(g.shape[0], n_w)
    grad = deriv.gradient()
    lam_g = ca.vertcat(*[ca.vec(lg) for lg in lam_g_all])
    H = deriv.hessian(n_w)
    g_jac = ca.vertcat(*g_jac_parts)
    f_grad = sum(f_grad_terms[1:], f_grad_terms[0])
    sweeps = _Sweeps(ca.Function("nlp_sweeps", [decision, pp],
                                 [ca.densify(g_jac), J, *sweep_outputs]), shapes, n_total)
    # dense gradient: the solver interface copies the output's nonzeros into an nx buffer
    grad_fn = _CostGradient(ca.Function("nlp_grad_f_assemble",
                                        [decision, pp, *gradients, *costs],
                                        [f_grad, ca.densify(grad)]), sweeps)
    hess_fn = _GaussNewtonHessian(
        ca.Function("nlp_hess_l_assemble", [decision, pp, lam_f, lam_g, *gauss_newton], [H]),
        sweeps)
    derivatives = {"jac_g": _ConstraintJacobian(sweeps), "grad_f": grad_fn,
                   "hess_lag": hess_fn}
    return {"x": decision, "f": f, "g": g}, derivatives


class _BufferCall:
    """Calls a CasADi function on numpy/memoryview buffers: CasADi's DM conversions cost
    about 0.1 us per number, more than the interval blocks' own arithmetic."""

    def __init__(self, fn: ca.Function) -> None:
        self._fn = fn
        self._buffer, self._eval = fn.buffer()
        # an input not given (None, as CasADi passes it) is zero; an output nobody asked
        # for still needs somewhere to go (made when first needed: they can be large)
        self._zeros: dict[int, np.ndarray] = {}
        self._spare: dict[int, np.ndarray] = {}

    def __call__(self, args: Sequence, results: Sequence) -> None:
        for i, a in enumerate(args):
            if a is None:
                if i not in self._zeros:
                    self._zeros[i] = np.zeros(self._fn.nnz_in(i))
                a = self._zeros[i]
            self._buffer.set_arg(i, a if isinstance(a, memoryview) else memoryview(a))
        for i, r in enumerate(results):
            if r is None:
                if i not in self._spare:
                    self._spare[i] = np.empty(self._fn.nnz_out(i))
                r = self._spare[i]
            self._buffer.set_res(i, r if isinstance(r, memoryview) else memoryview(r))
        self._eval()


class _Sweeps:
    """The intervals' forward sweeps at one point w: the continuity constraints g, their
    Jacobian's nonzeros, and per log the residuals' interval Jacobians J_r and the
    weighted residuals r. The solver asks for g's Jacobian, the cost's gradient and the
    Lagrangian's Hessian at each new iterate; the first of them sweeps, the others
    reuse it."""

    def __init__(self, fn: ca.Function, shapes: Sequence[tuple[int, int]],
                 n_total: int) -> None:
        self.function = fn
        self._call = _BufferCall(fn)
        self.shapes = list(shapes)          # per log (3M, V)
        self.n_total = n_total
        self.point = np.full(fn.nnz_in(0), np.nan)
        self._out = [np.empty(fn.nnz_out(i)) for i in range(fn.n_out())]

    def at(self, x: np.ndarray) -> list[np.ndarray]:
        """[g, Jacobian nonzeros, (J_r, r) per log] at ``x``."""
        if not np.array_equal(self.point, x):
            self.point[:] = x
            self._call([self.point, None], self._out)
        return self._out

    def per_log(self, x: np.ndarray):
        """Per log ((K, V, 3M) J_r^T of each interval, (K, 3M) r of each interval)."""
        out = self.at(x)
        for d, (n_r, V) in enumerate(self.shapes):
            jr, r = out[2 + 2 * d], out[3 + 2 * d]
            yield jr.reshape(-1, V, n_r), r.reshape(-1, n_r)


class _SweepCallback(ca.Callback):
    """A solver function served from :class:`_Sweeps`, with sparsities, names and a
    buffer evaluation (no DM conversion)."""

    names_in: tuple[str, ...] = ()
    names_out: tuple[str, ...] = ()

    def __init__(self, name: str, sweeps: _Sweeps, like: ca.Function) -> None:
        ca.Callback.__init__(self)
        self._sweeps = sweeps
        self._like = like            # a function of the same inputs and outputs
        self.construct(name, {})

    def get_n_in(self) -> int:
        return len(self.names_in)

    def get_n_out(self) -> int:
        return len(self.names_out)

    def get_name_in(self, i: int) -> str:
        return self.names_in[i]

    def get_name_out(self, i: int) -> str:
        return self.names_out[i]

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return self._like.sparsity_in(i)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self._like.sparsity_out(i)

    def has_eval_buffer(self) -> bool:
        return True


class _ConstraintJacobian(_SweepCallback):
    """The solver's ``jac_g`` (x, p) -> (g, dg/dw)."""

    names_in, names_out = ("x", "p"), ("g", "jac_g_x")

    def __init__(self, sweeps: _Sweeps) -> None:
        super().__init__("nlp_jac_g", sweeps, sweeps.function)

    def eval_buffer(self, arg: Sequence, res: Sequence) -> int:
        out = self._sweeps.at(np.frombuffer(arg[0], dtype=np.float64))
        for i in (0, 1):
            if res[i] is not None:
                np.frombuffer(res[i], dtype=np.float64)[:] = out[i]
        return 0


class _CostGradient(_SweepCallback):
    """The solver's ``grad_f`` (x, p) -> (f, df/dw): per interval J_r^T r / N and
    0.5 |r|^2 / N from the sweeps, placed (and the final nodes added) by ``assemble``."""

    names_in, names_out = ("x", "p"), ("f", "grad_f_x")

    def __init__(self, assemble: ca.Function, sweeps: _Sweeps) -> None:
        self._call = _BufferCall(assemble)
        self._blocks = [np.empty(assemble.nnz_in(2 + d)) for d in range(len(sweeps.shapes))]
        self._costs = [np.empty(1) for _ in sweeps.shapes]
        super().__init__("nlp_grad_f", sweeps, assemble)

    def eval_buffer(self, arg: Sequence, res: Sequence) -> int:
        x = np.frombuffer(arg[0], dtype=np.float64)
        n = self._sweeps.n_total
        for (Jt, r), grad, cost in zip(self._sweeps.per_log(x), self._blocks, self._costs,
                                       strict=True):
            grad[:] = np.matmul(Jt, r[:, :, None]).ravel() / n
            cost[0] = 0.5 * float(np.dot(r.ravel(), r.ravel())) / n
        self._call([arg[0], arg[1], *self._blocks, *self._costs], res)
        return 0


class _GaussNewtonHessian(_SweepCallback):
    """The solver's ``hess_lag`` (x, p, lam_f, lam_g) -> the Lagrangian's Hessian (upper
    triangle): per interval the Gauss-Newton block lam_f J_r^T J_r / N from the sweeps,
    placed (and the curvature added) by ``assemble``."""

    names_in, names_out = ("x", "p", "lam_f", "lam_g"), ("triu_hess_gamma_x_x",)

    def __init__(self, assemble: ca.Function, sweeps: _Sweeps) -> None:
        self._call = _BufferCall(assemble)
        self._blocks = [np.empty(assemble.nnz_in(4 + d)) for d in range(len(sweeps.shapes))]
        super().__init__("nlp_hess_l", sweeps, assemble)

    def eval_buffer(self, arg: Sequence, res: Sequence) -> int:
        x = np.frombuffer(arg[0], dtype=np.float64)
        scale = float(np.frombuffer(arg[2], dtype=np.float64)[0]) / self._sweeps.n_total
        for (Jt, _), out in zip(self._sweeps.per_log(x), self._blocks, strict=True):
            out[:] = gauss_newton_blocks(Jt, scale)
        self._call([*arg, *self._blocks], res)
        return 0


def gauss_newton_blocks(residual_jacobians_t: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """scale J_r^T J_r of each interval, flat (per interval its (V, V) block), from the
    intervals' transposed residual Jacobians J_r^T (K, V, 3M)."""
    H = np.matmul(residual_jacobians_t, residual_jacobians_t.transpose(0, 2, 1))
    H *= scale
    return H.ravel()


def _assemble(vals: list, rows: list, cols: list, nrow: int, ncol: int) -> ca.MX:
    """A sparse MX matrix from nonzero values and their (unique) positions."""
    v = ca.vertcat(*[ca.vec(x) for x in vals])
    r = np.concatenate([np.asarray(x, dtype=np.int64).ravel() for x in rows])
    c = np.concatenate([np.asarray(x, dtype=np.int64).ravel() for x in cols])
    order = np.lexsort((r, c))             # column-compressed order
    sp = ca.Sparsity.triplet(nrow, ncol, r[order].tolist(), c[order].tolist())
    if sp.nnz() != len(r):
        raise RuntimeError("duplicate entries in an assembled derivative")
    return ca.MX(sp, v[order.tolist()])
