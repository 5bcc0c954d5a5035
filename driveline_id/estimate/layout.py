"""Where the unknowns of the multiple-shooting NLP sit in its decision vector w, and its
constraints in g.

w = [theta | log 0: nodes, load | log 1: nodes, load | ...]; g = [log 0: continuity |
log 1: continuity | ...]. The covariance of a fit is reported for the variables
[theta | log 0: first node, load | log 1: ...] (:meth:`NlpLayout.covariance_index`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class LogSlots:
    """One log's block of the decision vector w and of the constraints g.

    Attributes
    ----------
    n_states
        States n of the log's model.
    n_intervals
        Shooting intervals K; the log has K + 1 nodes.
    nodes
        Slice of w: the node states x_0 .. x_K, node after node (n each), each state
        divided by its typical size (rad or rad/s over the same unit: dimensionless).
    load
        Index in w of the load l_d divided by its scale (Nm / Nm), or None when the
        load is held fixed.
    rows
        Slice of g: the continuity constraints x_{k+1} - F(x_k) of the K intervals,
        interval after interval (n each, in scaled states).
    """

    n_states: int
    n_intervals: int
    nodes: slice
    load: int | None
    rows: slice

    def node(self, k: int) -> slice:
        """Slice of w of node ``k``'s states."""
        start = self.nodes.start + self.n_states * k
        return slice(start, start + self.n_states)

    def interval_rows(self, k: int) -> slice:
        """Slice of g of interval ``k``'s continuity constraints."""
        start = self.rows.start + self.n_states * k
        return slice(start, start + self.n_states)

    @property
    def stop(self) -> int:
        """One past the log's last entry of w."""
        return self.nodes.stop + (0 if self.load is None else 1)


@dataclass(frozen=True)
class NlpLayout:
    """The decision vector w and constraints g of a fit.

    Attributes
    ----------
    theta
        Slice of w: the free parameters, each scaled to order one (value / scale, or
        scale / value for one estimated through its reciprocal; dimensionless).
    logs
        Per log, its nodes, load and continuity constraints (:class:`LogSlots`).
    n_w, n_g
        Lengths of w and g.
    """

    theta: slice
    logs: tuple[LogSlots, ...]
    n_w: int
    n_g: int

    @property
    def n_theta(self) -> int:
        return self.theta.stop - self.theta.start

    @classmethod
    def build(cls, n_theta: int, shapes: Sequence[tuple[int, int]],
              with_load: bool) -> NlpLayout:
        """The layout of ``n_theta`` free parameters and logs of (states n, intervals K)
        ``shapes``, each with its load in w if ``with_load``."""
        logs, col, row = [], n_theta, 0
        for n, K in shapes:
            nodes = slice(col, col + n * (K + 1))
            load = nodes.stop if with_load else None
            logs.append(LogSlots(n, K, nodes, load, slice(row, row + n * K)))
            col, row = logs[-1].stop, row + n * K
        return cls(slice(0, n_theta), tuple(logs), col, row)

    def covariance_index(self) -> list[int]:
        """Entries of w whose covariance a fit reports: theta, then per log its first
        node's states and its load."""
        idx = list(range(self.n_theta))
        for slots in self.logs:
            idx += list(range(slots.nodes.start, slots.nodes.start + slots.n_states))
            if slots.load is not None:
                idx.append(slots.load)
        return idx

    def covariance_load_index(self) -> list[int | None]:
        """Per log, the position of its load in :meth:`covariance_index` (None: fixed)."""
        out, pos = [], self.n_theta
        for slots in self.logs:
            pos += slots.n_states
            if slots.load is None:
                out.append(None)
            else:
                out.append(pos)
                pos += 1
        return out
