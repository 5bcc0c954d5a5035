"""Cost (3.2) and the fit % of the outputs."""

from __future__ import annotations

import numpy as np


def cost_weights(i_t: float, i_f: float) -> np.ndarray:
    """Weights of (3.2): 1, i_t^2, i_t^2 i_f^2 on engine, transmission, wheel speed."""
    return np.array([1.0, i_t**2, (i_t * i_f) ** 2])


def cost_32(y: np.ndarray, y_hat: np.ndarray, i_t: float, i_f: float) -> float:
    """Cost (3.2) of outputs ``y_hat`` against measurements ``y``, both (N, 3); a speed
    the log lacks (NaN) has no term."""
    e = np.asarray(y) - np.asarray(y_hat)
    e = np.where(np.isfinite(e), e, 0.0)
    return float(np.sum(e * e * cost_weights(i_t, i_f)))


def channel_weights(i_t: float, i_f: float, present: np.ndarray) -> np.ndarray:
    """The weights of (3.2) on the speeds a log has (0 on a missing one)."""
    return cost_weights(i_t, i_f) * np.asarray(present, dtype=float)


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
    """Fit % per channel, 100 (1 - ||y - y_hat|| / ||y - mean(y)||) (docs/file-formats.md)."""
    y = np.asarray(y)
    num = np.linalg.norm(y - y_hat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return 100.0 * (1.0 - num / np.where(den > 0, den, np.nan))

