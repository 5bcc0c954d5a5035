"""The data of one log as the estimator takes it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Dataset:
    """One log's data on a uniform grid, as the estimator takes it."""

    t: np.ndarray            # (N,) s
    y: np.ndarray            # (N, 3) engine, transmission, wheel speed [rad/s]
    u: np.ndarray            # (N,) M_m - M_fr:m [Nm]
    gear: int
    name: str = "log"
    #: the prepared data it came from (the log as logged, the sensor timing used), if any
    prepared: Any = None

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def cog_shift(self) -> dict[str, float] | None:
        """Cogs per revolution the speed samples were moved back with, or None."""
        return getattr(self.prepared, "cog_shift", None)

    @property
    def can_reshift(self) -> bool:
        """Whether the data can be prepared again with other sensor timing."""
        return getattr(self.prepared, "raw", None) is not None

    @property
    def present(self) -> np.ndarray:
        """Which of the three speeds the log has (a recording may lack the transmission
        speed): a missing one is NaN and drops out of cost (3.2)."""
        return np.isfinite(self.y).any(axis=0)

    @classmethod
    def from_prepared(cls, prep) -> Dataset:
        """From a :class:`driveline_id.preprocess.Prepared`."""
        return cls(np.asarray(prep.t), np.asarray(prep.y), np.asarray(prep.u), int(prep.gear),
                   str(getattr(prep, "source", "log")), prep)

    def reshifted(self, cogs: dict[str, float] | None) -> Dataset:
        """The same samples prepared again with the speed readings moved back by the cog
        intervals of ``cogs`` (:meth:`driveline_id.preprocess.Prepared.reshifted`)."""
        d = Dataset.from_prepared(self.prepared.reshifted(cogs))
        n = len(self.t)
        return Dataset(d.t[:n], d.y[:n], d.u[:n], d.gear, self.name, d.prepared)

    def head(self, n: int) -> Dataset:
        """The first ``n`` samples."""
        return Dataset(self.t[:n], self.y[:n], self.u[:n], self.gear, self.name, self.prepared)
