"""The scene file: the one contract between the Blender add-on and the backend."""

from .format import FORMAT_NAME, FORMAT_VERSION, SceneFile, load_scene_file, parse_scene

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SceneFile", "load_scene_file", "parse_scene"]
