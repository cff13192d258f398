"""Blender extension entry point: the add-on lives in rpnn_addon/ (see blender_manifest.toml)."""

from .rpnn_addon import register, unregister

__all__ = ["register", "unregister"]
