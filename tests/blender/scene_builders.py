"""Blender scenes for the add-on tests (imported inside Blender snippets)."""

import math

import bpy
import numpy as np
from mathutils import Euler, Matrix

from rpnn.volume.vdb import write_float_grid


def empty_scene() -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def cloud_vdb(path: str, n: int = 16, voxel: float = 0.1) -> str:
    axis = np.linspace(-1, 1, n)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    values = np.clip(1.1 - np.sqrt(x * x + y * y + z * z), 0, 1).astype(np.float32)
    write_float_grid(path, "density", values, voxel_size=voxel)
    return path


def _empty_material(name: str):
    """A node material with only its Material Output: (material, node tree, output node)."""
    material = bpy.data.materials.new(name)
    material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    return material, tree, tree.nodes.new("ShaderNodeOutputMaterial")


def principled_material(name="cloud", color=(0.9, 0.9, 0.9), density=5.0, anisotropy=0.5,
                        absorption=(0.0, 0.0, 0.0)) -> bpy.types.Material:
    material, tree, out = _empty_material(name)
    node = tree.nodes.new("ShaderNodeVolumePrincipled")
    node.inputs["Color"].default_value = (*color, 1.0)
    node.inputs["Density"].default_value = density
    node.inputs["Anisotropy"].default_value = anisotropy
    node.inputs["Absorption Color"].default_value = (*absorption, 1.0)
    tree.links.new(node.outputs[0], out.inputs["Volume"])
    return material


def add_volume(scene, vdb_path: str, material=None, location=(0, 0, 0), scale=(1, 1, 1), name="cloud"):
    data = bpy.data.volumes.new(name)
    data.filepath = vdb_path
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.scale = scale
    scene.collection.objects.link(obj)
    data.materials.append(material or principled_material())
    return obj


def add_sun(scene, rotation_deg=(0, 0, 0), energy=3.0, color=(1, 1, 1), angle_deg=0.5, name="sun"):
    light = bpy.data.lights.new(name, "SUN")
    light.energy = energy
    light.color = color
    light.angle = math.radians(angle_deg)
    obj = bpy.data.objects.new(name, light)
    obj.rotation_euler = Euler([math.radians(a) for a in rotation_deg])
    scene.collection.objects.link(obj)
    return obj


def add_camera(scene, location=(0, -5, 0), rotation_deg=(90, 0, 0), resolution=(24, 16), lens=50.0):
    data = bpy.data.cameras.new("camera")
    data.lens = lens
    obj = bpy.data.objects.new("camera", data)
    obj.location = location
    obj.rotation_euler = Euler([math.radians(a) for a in rotation_deg])
    scene.collection.objects.link(obj)
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    return obj


def set_world(scene, color=(0.1, 0.15, 0.3), strength=1.0):
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (*color, 1.0)
    background.inputs["Strength"].default_value = strength
    scene.world = world


def basic_scene(tmp: str, resolution=(24, 16)):
    scene = empty_scene()
    vdb = cloud_vdb(f"{tmp}/cloud.vdb")
    volume = add_volume(scene, vdb, location=(-0.8, -0.8, -0.8))
    add_sun(scene, rotation_deg=(40, 0, 30))
    add_camera(scene, resolution=resolution)
    set_world(scene)
    return scene, volume


def exr_output(scene, path: str, work: str) -> None:
    """The RPNN engine renders `scene` to 32-bit EXR at `path`, its work files in `work`
    (after rpnn_addon.register())."""
    scene.render.engine = "RPNN"
    scene.rpnn.output_dir = work
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.view_settings.view_transform = "Standard"
    scene.render.filepath = path


def path_traced_frames_scene(tmp: str):
    """basic_scene path traced by the RPNN engine into frames tmp/frames/f_####.exr."""
    scene, volume = basic_scene(tmp)
    exr_output(scene, f"{tmp}/frames/f_", tmp)
    scene.rpnn.method = "PATH_TRACE"
    return scene, volume


def matrix_list(m: Matrix):
    return [list(row) for row in m]


def scatter_material(name="scatter", phase="HENYEY_GREENSTEIN", anisotropy=0.0, diameter=10.0,
                     color=(0.9, 0.9, 0.9), density=5.0, absorption=True) -> bpy.types.Material:
    """Attribute("density") x density -> Volume Scatter (+ Volume Absorption through Add Shader)."""
    material, tree, out = _empty_material(name)
    attribute = tree.nodes.new("ShaderNodeAttribute")
    attribute.attribute_name = "density"
    scale = tree.nodes.new("ShaderNodeMath")
    scale.operation = "MULTIPLY"
    scale.inputs[1].default_value = density
    tree.links.new(attribute.outputs["Fac"], scale.inputs[0])
    scatter = tree.nodes.new("ShaderNodeVolumeScatter")
    scatter.phase = phase
    if phase == "MIE":  # the node shows only the inputs of its phase
        scatter.inputs["Diameter"].default_value = diameter
    else:
        scatter.inputs["Anisotropy"].default_value = anisotropy
    scatter.inputs["Color"].default_value = (*color, 1)
    tree.links.new(scale.outputs[0], scatter.inputs["Density"])
    if not absorption:
        tree.links.new(scatter.outputs[0], out.inputs["Volume"])
        return material
    absorb = tree.nodes.new("ShaderNodeVolumeAbsorption")
    absorb.inputs["Color"].default_value = (*color, 1)
    tree.links.new(scale.outputs[0], absorb.inputs["Density"])
    add = tree.nodes.new("ShaderNodeAddShader")
    tree.links.new(scatter.outputs[0], add.inputs[0])
    tree.links.new(absorb.outputs[0], add.inputs[1])
    tree.links.new(add.outputs[0], out.inputs["Volume"])
    return material
