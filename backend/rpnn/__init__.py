"""RPNN backend: scene file -> volumes, lights, camera -> path tracing -> EXR.

Pure Python + numpy + numba + torch; never imports bpy.
"""

__version__ = "0.1.0"
