"""The camera: Blender's framing, reproduced exactly, and ray generation.

The view plane follows Blender's `BKE_camera_params_compute_viewplane` (also what
Cycles uses): the sensor fit picks which image axis the sensor size spans, lens
shift is in units of that axis, and pixel aspect scales the vertical axis. The
camera looks along its local -Z with +Y up; image row 0 is the top row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

PERSPECTIVE = 0
ORTHOGRAPHIC = 1


@dataclass
class Camera:
    camera_to_world: np.ndarray  # 4x4, rigid (Blender's matrix_world of the camera)
    projection: str  # "perspective" | "orthographic"
    width: int
    height: int
    focal_length_mm: float = 50.0
    sensor_width_mm: float = 36.0
    sensor_height_mm: float = 24.0
    sensor_fit: str = "auto"  # "auto" | "horizontal" | "vertical"
    shift: tuple[float, float] = (0.0, 0.0)
    ortho_scale: float = 1.0
    pixel_aspect: tuple[float, float] = (1.0, 1.0)

    def view_plane(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) in camera space: on the plane z = -1 for a
        perspective camera, in scene units for an orthographic one."""
        aspect_x, aspect_y = self.pixel_aspect
        y_correction = aspect_y / aspect_x
        fit = self.sensor_fit
        if fit == "auto":
            fit = "horizontal" if aspect_x * self.width >= aspect_y * self.height else "vertical"
        if self.projection == "orthographic":
            size = self.ortho_scale
        else:
            sensor = self.sensor_height_mm if self.sensor_fit == "vertical" else self.sensor_width_mm
            size = sensor / self.focal_length_mm
        view_factor = self.width if fit == "horizontal" else y_correction * self.height
        pixel_size = size / view_factor
        dx = self.shift[0] * view_factor
        dy = self.shift[1] * view_factor
        xmin = (-0.5 * self.width + dx) * pixel_size
        xmax = (0.5 * self.width + dx) * pixel_size
        ymin = (-0.5 * y_correction * self.height + dy) * pixel_size
        ymax = (0.5 * y_correction * self.height + dy) * pixel_size
        return xmin, xmax, ymin, ymax

    def packed(self) -> np.ndarray:
        """The float64 row that `generate_ray` reads."""
        xmin, xmax, ymin, ymax = self.view_plane()
        kind = ORTHOGRAPHIC if self.projection == "orthographic" else PERSPECTIVE
        return np.concatenate([np.asarray(self.camera_to_world, dtype=np.float64)[:3, :4].ravel(),
                               [kind, xmin, xmax, ymin, ymax, self.width, self.height]])


@njit(cache=True)
def generate_ray(cam, px, py, u, v):
    """World-space origin and unit direction through image point (px + u, py + v),
    px from the left, py from the top, u and v in [0, 1)."""
    width = cam[17]
    height = cam[18]
    x = cam[13] + (px + u) / width * (cam[14] - cam[13])
    y = cam[16] - (py + v) / height * (cam[16] - cam[15])
    if cam[12] == ORTHOGRAPHIC:
        lx, ly, lz = x, y, 0.0
        cx, cy, cz = 0.0, 0.0, -1.0
    else:
        lx, ly, lz = 0.0, 0.0, 0.0
        cx, cy, cz = x, y, -1.0
    ox = cam[0] * lx + cam[1] * ly + cam[2] * lz + cam[3]
    oy = cam[4] * lx + cam[5] * ly + cam[6] * lz + cam[7]
    oz = cam[8] * lx + cam[9] * ly + cam[10] * lz + cam[11]
    dx = cam[0] * cx + cam[1] * cy + cam[2] * cz
    dy = cam[4] * cx + cam[5] * cy + cam[6] * cz
    dz = cam[8] * cx + cam[9] * cy + cam[10] * cz
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    return ox, oy, oz, dx * inv, dy * inv, dz * inv
