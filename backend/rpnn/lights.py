"""Lights: sun lamps (distant lights with an angular diameter, as in Cycles) and a uniform
sky (docs/path-tracer.md, "Lights").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .frame import direction_around
from .rng import next_uniform

# Layout of a packed sun row: toward-sun direction (0:3), per-sample weight L / pdf
# per channel (3:6), cos of the half angle (6).
SUN_COS_HALF_ANGLE = 6
SUN_ROW = 7


@dataclass
class Sun:
    direction: np.ndarray  # unit direction the light travels (Blender: the lamp's local -Z)
    irradiance: np.ndarray  # RGB, W/m^2 on a surface facing the sun
    angle: float = 0.0  # angular diameter, radians

    def packed(self) -> np.ndarray:
        """Toward-sun direction, the per-sample weight L / pdf per channel, cos h."""
        cos_half = math.cos(0.5 * self.angle)
        weight = np.asarray(self.irradiance, dtype=np.float64) * 2.0 / (1.0 + cos_half)
        return np.concatenate([-np.asarray(self.direction, dtype=np.float64), weight, [cos_half]])


def pack_suns(suns: list[Sun]) -> np.ndarray:
    rows = [s.packed() for s in suns if np.max(s.irradiance) > 0.0]
    return np.array(rows, dtype=np.float64).reshape(len(rows), SUN_ROW)


@njit(cache=True)
def sample_sun_direction(sun, state):
    """A direction toward the sun, uniform over its disc (weight: the row's 3:6)."""
    cos_half = sun[SUN_COS_HALF_ANGLE]
    if cos_half >= 1.0:
        return sun[0], sun[1], sun[2], state
    u1, state = next_uniform(state)
    u2, state = next_uniform(state)
    cos_theta = 1.0 - u1 * (1.0 - cos_half)
    lx, ly, lz = direction_around(sun[0], sun[1], sun[2], cos_theta, 2.0 * math.pi * u2)
    return lx, ly, lz, state
