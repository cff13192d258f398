"""Cycles as the independent reference: render a scene file with Blender's Cycles.

`runner` (pure Python) starts Blender's Python in a separate process on
`blender_scene.py`, the only file of the backend that imports bpy, and it is never
imported by the backend itself. `fine_grid` writes Cycles' copy of a scene with its
optically thick voxels refined, as the benchmarks hand it to Cycles.
"""
