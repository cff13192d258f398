"""RPNN backend: scene file -> volumes, lights, camera -> path tracing -> EXR.

Pure Python + numpy + numba + torch; never imports bpy. Importing it sets nothing up: a
library user calls `rpnn.process.use_kernel_cache_of_these_sources()` before importing
any module with kernels (and `rpnn.process.set_threads` to limit the threads).
"""

__version__ = "0.1.0"
