"""Counter-seeded random numbers for the tracing kernels.

Every path owns a 64-bit state derived from (seed, pixel, sample), so an image is
identical for a seed whatever the thread count or the order of sample batches.
Functions return (value, new_state) so they work unchanged in numba kernels.
"""

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_INV_2_53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def _mix64(z):
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def seed_state(seed, stream, index):
    """State for path `index` of `stream` (e.g. pixel) under a user seed."""
    z = _mix64(np.uint64(seed) * _GOLDEN + np.uint64(0x632BE59BD9B4E019))
    z = _mix64(z ^ (np.uint64(stream) * _MIX1))
    return _mix64(z ^ (np.uint64(index) * _MIX2))


@njit(cache=True, inline="always")
def next_uniform(state):
    """A uniform double in [0, 1) with 53 random bits (splitmix64)."""
    state = state + _GOLDEN
    z = _mix64(state)
    return np.float64(z >> np.uint64(11)) * _INV_2_53, state
