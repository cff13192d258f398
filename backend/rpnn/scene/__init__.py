"""The scene file: the one contract between the Blender add-on and the backend.

schema: the format itself (standard library only, shared with the add-on); format: the
backend's reader; build: media, lights and camera for the kernels."""
