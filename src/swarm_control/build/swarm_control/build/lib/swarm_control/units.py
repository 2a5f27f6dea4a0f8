"""Mapping between model units and the arena's metres and seconds.

Pure module. One model length unit is ``length_scale_m`` metres; one model time unit is
``time_scale_s`` seconds. Positions: x_m = L x_model; velocities: v_mps = (L / T) v_model;
times: t_s = T t_model.

Defaults (see the package README, "Units"): L = 0.05 m and T = 0.25 s, chosen with
``simulate`` on config/experiment2.yaml (figures in bench/RESULTS.md). Two robots at rest
settle 5.71 units (0.29 m) apart; a 20 Hz controller steps 0.2 model time units per period,
well inside RK4's stability.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt
from swarm_control.errors import ScaleError

FloatArray = npt.NDArray[np.float64]

DEFAULT_LENGTH_SCALE_M = 0.05
DEFAULT_TIME_SCALE_S = 0.25


@dataclass(frozen=True)
class ModelScale:
    """Metres and seconds per model unit.

    Attributes:
        length_scale_m: Metres per model length unit (> 0).
        time_scale_s: Seconds per model time unit (> 0).

    """

    length_scale_m: float = DEFAULT_LENGTH_SCALE_M
    time_scale_s: float = DEFAULT_TIME_SCALE_S

    def __post_init__(self) -> None:
        """Reject scales that are not finite and positive."""
        for name in ('length_scale_m', 'time_scale_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ScaleError(f'{name} must be finite and > 0, got {value}')

    @property
    def speed_scale_mps(self) -> float:
        """Metres per second per model speed unit."""
        return self.length_scale_m / self.time_scale_s

    def positions_to_model(self, positions_m: FloatArray) -> FloatArray:
        """Convert arena positions (m) to model units."""
        return np.asarray(positions_m, dtype=np.float64) / self.length_scale_m

    def positions_to_arena(self, positions: FloatArray) -> FloatArray:
        """Convert model positions to arena metres."""
        return np.asarray(positions, dtype=np.float64) * self.length_scale_m

    def velocities_to_model(self, velocities_mps: FloatArray) -> FloatArray:
        """Convert arena velocities (m/s) to model units."""
        return np.asarray(velocities_mps, dtype=np.float64) / self.speed_scale_mps

    def velocities_to_arena(self, velocities: FloatArray) -> FloatArray:
        """Convert model velocities to m/s."""
        return np.asarray(velocities, dtype=np.float64) * self.speed_scale_mps

    def time_to_model(self, seconds: float) -> float:
        """Convert a duration in seconds to model time."""
        return seconds / self.time_scale_s
