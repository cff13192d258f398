"""Small vector helpers shared by the kernels (numba-compiled, tuple based)."""

import math

from numba import njit


@njit(cache=True, inline="always")
def dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


@njit(cache=True, inline="always")
def orthonormal_basis(nx, ny, nz):
    """Two unit vectors completing the unit vector n to a right-handed frame
    (Duff et al. 2017, branchless)."""
    sign = math.copysign(1.0, nz)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx,
            b, sign + ny * ny * a, -ny)


@njit(cache=True, inline="always")
def direction_around(nx, ny, nz, cos_theta, phi):
    """The unit direction at polar angle acos(cos_theta), azimuth phi about n."""
    sin_theta = math.sqrt(max(0.0, 1.0 - cos_theta * cos_theta))
    t1x, t1y, t1z, t2x, t2y, t2z = orthonormal_basis(nx, ny, nz)
    c = sin_theta * math.cos(phi)
    s = sin_theta * math.sin(phi)
    return (cos_theta * nx + c * t1x + s * t2x,
            cos_theta * ny + c * t1y + s * t2y,
            cos_theta * nz + c * t1z + s * t2z)
