"""The RQV reference controller (5.1) the speed controller is compared with (ch. 5).

``u = u0 + K_p (r i - theta_m')``: a proportional feedback on the engine speed, the
stationary torque u0 (5.4) as feed-forward.
"""

from __future__ import annotations

import numpy as np

from .closedloop import DesignModel, Law

#: RQV gains of figure 5.1
RQV_GAINS = (8.0, 25.0, 85.0)


def rqv_feedforward(dm: DesignModel, K_p: float, r: np.ndarray | float,
                    load_assumed: float) -> np.ndarray:
    """Feed-forward of the RQV law (5.1): ``u0(r) + K_p i r``.

    ``u0`` is the stationary torque (5.4) at the reference speed for the load the RQV
    controller assumes: the true load keeps the stationary level the same for all
    gains (figure 5.1); 0 gives RQV's load-dependent stationary error (figure 5.5).
    """
    st = dm.stationary
    r = np.asarray(r, dtype=float)
    return st.lambda_x * r + st.lambda_l * load_assumed + K_p * dm.i * r


def rqv_law(K_p: float, name: str | None = None) -> Law:
    """RQV law (5.1) as feedback ``K_p`` on the measured engine speed."""
    return Law(name or f"rqv_kp{K_p:g}", K_y=np.array([K_p, 0.0, 0.0]))
