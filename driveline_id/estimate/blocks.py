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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..simulate import step_matrix
from .layout import LogSlots, NlpLayout
from .native import EXPECTED_CALLS, native_functions
from .parameters import FreeParameters
from .shooting import ShootingLog, Unknowns, map_intervals

#: affine models whose step takes sub-steps step with their step matrix
#: (:func:`~driveline_id.simulate.step_matrix`)
STEP_AS_MATRIX = True


@dataclass(frozen=True)
class _IntervalFunctions:
    """SX functions of one log's shooting interval and of its final node.

    The interval's local variables v are (node state x_k, theta[, scaled load]), V of
    them; each function takes (x_k, u[0..M], y (3, M), theta, load) and:
    ``evaluate`` -> (x_{k+1} scaled, weighted residuals); ``jacobian`` -> (x_{k+1},
    -dx_{k+1}/dv dense, column-major; ``jac_mask`` its structural nonzeros);
    ``gradient`` -> (weighted residuals, d(cost)/dv); ``hessian`` (also lambda_k,
    lambda_f) -> the upper triangle of the Lagrangian's block (V, V), the entries
    (``hess_rows``, ``hess_cols``) in that order. The Jacobian and the gradient carry the
    values they are derivatives of, which their sweeps compute anyway, so that the
    solver's Jacobian and gradient calls do not simulate the intervals a second time.
    ``final`` (x_K, theta, load) -> (squared residual, gradient) of the last node,
    ``final_hessian`` (also lambda_f) its Gauss-Newton block.
    """

    evaluate: ca.Function
    jacobian: ca.Function
    jac_mask: np.ndarray
    gradient: ca.Function
    hessian: ca.Function
    hess_rows: np.ndarray
    hess_cols: np.ndarray
    final: ca.Function
    final_hessian: ca.Function
    n_local: int
    #: an affine model's (theta, load) -> (Phi, dPhi/d(theta, load)), which every block
    #: but ``evaluate`` takes after ``load`` (with (theta, load) again), ``evaluate``
    #: Phi only; None: the blocks integrate the step themselves
    step_matrices: ca.Function | None = None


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
    v = ca.vertcat(xs, theta, load_s) if has_load else ca.vertcat(xs, theta)
    V = v.shape[0]
    phi = step_matrix(log.step) if STEP_AS_MATRIX and log.substeps > 1 else None
    if phi is None:
        xnext, r = _interval_residuals(log, xs, useg, yseg, p, log.step)
        xnext_eval, r_eval, extra, extra_eval, matrices = xnext, r, [], [], None
    else:
        # an affine model whose step takes sub-steps: the step is Phi(p) [x; u0; u1; 1],
        # Phi the same for every interval, so it is computed once per evaluation
        # (``matrices``) with its derivative in (theta, load); each interval takes both
        # and steps with their first-order expansion about the point they were computed
        # at, which has the step's value and first derivatives there (the propeller
        # shaft's six RK4 sub-steps: its Hessian block 17 000 instructions instead of
        # 77 000). One sub-step gains little (Model 1 with the sensor lag's Hessian block
        # 4 000 instead of 6 800) and keeps its integrated blocks: the regrouped
        # arithmetic moves an ill-conditioned refit's path (a bench diagnosis's backlash
        # refits 687 iterations against 472, the same optimum)
        vp = v[n:]
        Phi = phi(p)
        dPhi = ca.jacobian(ca.vec(Phi), vp)
        Phi_0 = ca.SX.sym("Phi", Phi.sparsity())
        dPhi_0 = ca.SX.sym("dPhi", dPhi.sparsity())
        vp_0 = ca.SX.sym("vp", vp.shape[0])
        expanded = Phi_0 + ca.reshape(ca.mtimes(dPhi_0, vp - vp_0), Phi.shape)
        xnext, r = _interval_residuals(log, xs, useg, yseg, p, _matrix_step(expanded))
        xnext_eval, r_eval = _interval_residuals(log, xs, useg, yseg, p, _matrix_step(Phi_0))
        extra, extra_eval = [Phi_0, dPhi_0, vp_0], [Phi_0]
        matrices = ca.Function("step_matrices", [theta, load_s], [Phi, dPhi])
        curvature = False         # the continuity constraints are linear in the states
    Jg = ca.jacobian(xnext, v)
    Jr = ca.jacobian(r, v)
    grad = ca.gradient(0.5 * ca.sumsqr(r), v) / n_total     # reverse mode: cheap
    Hl = lam_f * ca.mtimes(Jr.T, Jr) / n_total
    if curvature:
        Cxx = -ca.hessian(ca.dot(lam, xnext), xs)[0]
        Hl = Hl + ca.diagcat(Cxx, ca.SX.zeros(V - n, V - n))
    # the upper triangle only: the block is symmetric (J_r^T J_r entry by entry, the
    # curvature's lower half left out), and the lower half's arithmetic is not compiled
    hess_cols, hess_rows = np.tril_indices(V)          # column-major upper triangle
    hess_tri = ca.vertcat(*[Hl[int(a), int(b)] for a, b in zip(hess_rows, hess_cols,
                                                                strict=True)])
    args = [xs, useg, yseg, theta, load_s, *extra]
    final, final_hessian = _final_node_functions(log, p, theta, load_s, lam_f, has_load,
                                                 n_total)
    return _IntervalFunctions(
        evaluate=ca.Function("interval_eval", [*args[:5], *extra_eval], [xnext_eval, r_eval]),
        jacobian=ca.Function("interval_jac", args, [xnext, ca.vec(ca.densify(-Jg))]),
        jac_mask=(ca.DM.ones(Jg.sparsity()).full() != 0).ravel(order="F"),
        gradient=ca.Function("interval_grad", args, [r, ca.densify(grad)]),
        hessian=ca.Function("interval_hess", [*args, lam, lam_f], [hess_tri]),
        hess_rows=hess_rows, hess_cols=hess_cols, final=final, final_hessian=final_hessian,
        n_local=V, step_matrices=matrices)


def _interval_residuals(log: ShootingLog, xs: ca.SX, useg: ca.SX, yseg: ca.SX, p: ca.SX,
                        step) -> tuple[ca.SX, ca.SX]:
    """(x_{k+1} scaled, weighted residuals of (3.2)) of one interval of M grid steps of
    ``step`` (x, u0, u1, p) -> x_next from the scaled node state ``xs``."""
    xk = ca.DM(log.state_scale) * xs
    ys = []
    for k in range(log.samples_per_node):
        ys.append(log.reading(xk, useg[k], p))
        xk = step(xk, useg[k], useg[k + 1], p)
    weight = ca.DM(log.output_weight)
    r = ca.vec((yseg - ca.horzcat(*ys)) * ca.repmat(weight, 1, log.samples_per_node))
    return xk / ca.DM(log.state_scale), r


def _matrix_step(Phi: ca.SX):
    """The step ``x_next = Phi [x; u0; u1; 1]`` (:func:`~driveline_id.simulate.step_matrix`)."""
    return lambda x, u0, u1, p: ca.mtimes(Phi, ca.vertcat(x, u0, u1, 1.0))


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
    grad_cost: ca.MX         # the same term, from the gradient's mapped call
    jacobian: ca.MX          # (n V, K)
    gradient: ca.MX          # (V, K)
    hessian: ca.MX           # (V (V + 1) / 2, K)
    final_gradient: ca.MX    # (V,)
    final_hessian: ca.MX     # (V V,)
    multipliers: ca.MX       # the log's constraint multipliers (n, K)


def _mapped_blocks(fns: _IntervalFunctions, log: ShootingLog, nodes: ca.MX,
                   load: ca.MX | None, theta: ca.MX, lam_f: ca.MX, d: int,
                   n_total: int) -> _MappedBlocks:
    K, M = log.n_intervals, log.samples_per_node
    load_arg = load if load is not None else ca.MX(0.0)
    U = ca.DM(log.inputs)
    # columns kM..kM+M-1 belong to interval k; a missing speed has weight 0
    Y = ca.DM(np.nan_to_num(log.data.y[:K * M]).T)
    args = (nodes[:, :-1], U, Y, theta, load_arg)
    final_sq, final_grad = fns.final(nodes[:, -1], theta, load_arg)
    final_hess = fns.final_hessian(nodes[:, -1], theta, load_arg, lam_f)
    # evaluated once per iteration over every interval (the intervals themselves twice:
    # for the objective and for the constraints): compiled where possible
    nat_jac, nat_grad, nat_hess, nat_eval = native_functions(
        [fns.jacobian, fns.gradient, fns.hessian, fns.evaluate], K,
        calls=[EXPECTED_CALLS] * 3 + [2 * EXPECTED_CALLS])
    eval_args = args
    if fns.step_matrices is not None:
        # Phi and its derivative once per evaluation of each NLP function, passed to
        # every interval (in the virtual machine: the propeller shaft's 74 000
        # instructions 0.4 ms, a tenth of one block's evaluation over the intervals)
        Phi, dPhi = fns.step_matrices(theta, load_arg)
        vp = ca.vertcat(theta, load) if load is not None else theta
        eval_args = (*args, Phi)
        args = (*args, Phi, dPhi, vp)
    Xn, R = map_intervals(fns.evaluate, K, nat_eval)(*eval_args)
    Xn_jac, jac = map_intervals(fns.jacobian, K, nat_jac)(*args)
    R_grad, grad = map_intervals(fns.gradient, K, nat_grad)(*args)
    lam_d = ca.MX.sym(f"lam{d}", log.n_states, K)
    hess = map_intervals(fns.hessian, K, nat_hess)(*args, lam_d, ca.repmat(lam_f, 1, K))
    return _MappedBlocks(ca.vec(nodes[:, 1:] - Xn), 0.5 * (ca.sumsqr(R) + final_sq) / n_total,
                         ca.vec(nodes[:, 1:] - Xn_jac),
                         0.5 * (ca.sumsqr(R_grad) + final_sq) / n_total,
                         jac, grad, hess, final_grad, final_hess, lam_d)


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
                    fns: _IntervalFunctions) -> None:
        """Upper triangle in global order: entries that touch node states are unique per
        interval, parameter/load entries are summed over the intervals."""
        n, K, n_theta, V = slots.n_states, slots.n_intervals, self.n_theta, fns.n_local
        # the intervals' blocks: their local upper triangle, each pair placed at its
        # global (row <= col); the pair's two entries are equal
        a, b = fns.hess_rows, fns.hess_cols
        touch_tri = (a < n) | (b < n)
        w_a, w_b = loc[:, a[touch_tri]], loc[:, b[touch_tri]]
        sel = (np.arange(K)[:, None] * len(a) + np.flatnonzero(touch_tri)[None, :]).ravel()
        self._add_hess(ca.vec(blocks.hessian)[sel.tolist()], np.minimum(w_a, w_b).ravel(),
                       np.maximum(w_a, w_b).ravel())
        # final node block (V, V)
        local_row, local_col = np.meshgrid(np.arange(V), np.arange(V), indexing="ij")
        local_row, local_col = local_row.ravel(order="F"), local_col.ravel(order="F")
        touch_x = (local_row < n) | (local_col < n)
        loc_final = np.concatenate([slots.node(K).start + np.arange(n), np.arange(n_theta),
                                    [slots.load] if slots.load is not None else []]
                                   ).astype(np.int64)
        fin_row, fin_col = loc_final[local_row], loc_final[local_col]
        keep_final = touch_x & (fin_row <= fin_col)
        self._add_hess(blocks.final_hessian[np.flatnonzero(keep_final).tolist()],
                       fin_row[keep_final], fin_col[keep_final])
        # parameter/load blocks (local indices >= n, upper triangle), summed
        par_tri = np.flatnonzero(~touch_tri)
        par_full = (a[par_tri] + V * b[par_tri]).tolist()
        Hpar = ca.sum2(blocks.hessian[par_tri.tolist(), :]) + blocks.final_hessian[par_full]
        for q_pos, q in enumerate(par_tri):
            i_loc, j_loc = int(a[q]) - n, int(b[q]) - n
            if j_loc < n_theta:
                self.hes_theta[i_loc + n_theta * j_loc] += Hpar[q_pos]
            else:
                row = i_loc if i_loc < n_theta else slots.load
                self._add_hess(Hpar[q_pos], np.array([row]), np.array([slots.load]))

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
    for d, (log, slots) in enumerate(zip(logs, layout.logs, strict=True)):
        fns = _interval_functions(log, params, slots.load is not None, n_total, curvature)
        blocks = _mapped_blocks(fns, log, unknowns.nodes[d], unknowns.loads[d],
                                unknowns.theta, lam_f, d, n_total)
        g_parts.append(blocks.continuity)
        f_terms.append(blocks.cost)
        g_jac_parts.append(blocks.jac_continuity)
        f_grad_terms.append(blocks.grad_cost)
        loc = _local_index(slots, params.n_theta, fns.n_local)
        deriv.add_jacobian(blocks, slots, loc, fns.jac_mask, fns.n_local)
        deriv.add_gradient(blocks, slots, fns.n_local)
        deriv.add_hessian(blocks, slots, loc, fns)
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
    jac_fn = ca.Function("nlp_jac_g", [decision, pp], [ca.densify(g_jac), J], ["x", "p"],
                         ["g", "jac_g_x"])
    # dense: the solver interface copies the output's nonzeros into an nx-long buffer
    grad_fn = ca.Function("nlp_grad_f", [decision, pp], [f_grad, ca.densify(grad)],
                          ["x", "p"], ["f", "grad_f_x"])
    hess_fn = ca.Function("nlp_hess_l", [decision, pp, lam_f, lam_g], [H],
                          ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    derivatives = {"jac_g": jac_fn, "grad_f": grad_fn, "hess_lag": hess_fn}
    return {"x": decision, "f": f, "g": g}, derivatives


def _assemble(vals: list, rows: list, cols: list, nrow: int, ncol: int) -> ca.MX:
    """A sparse MX matrix from nonzero values and their (unique) positions."""
    v = ca.vertcat(*[ca.vec(x) for x in vals])
    r = np.concatenate([np.asarray(x, dtype=np.int64).ravel() for x in rows])
    c = np.concatenate([np.asarray(x, dtype=np.int64).ravel() for x in cols])
    order = np.lexsort((r, c))             # column-compressed order
    rs, cs = r[order], c[order]
    if np.any((np.diff(rs) == 0) & (np.diff(cs) == 0)):
        raise RuntimeError("duplicate entries in an assembled derivative")
    # the compressed columns directly: CasADi's triplet constructor sorts again
    colind = np.concatenate(([0], np.cumsum(np.bincount(cs, minlength=ncol))))
    sp = ca.Sparsity(nrow, ncol, colind.tolist(), rs.tolist())
    return ca.MX(sp, v[order.tolist()])
