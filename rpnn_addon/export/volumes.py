"""Volume objects: their density grid (file-backed or evaluated) and their material.

Material semantics are Cycles' (kernel/svm/closure.h):
- Principled Volume: sigma_s = Color x Density, sigma_a = max(1 - Color, 0) x
  max(1 - sqrt(Absorption Color), 0) x Density, HG with g = Anisotropy, density
  grid = Density Attribute;
- Volume Scatter: sigma_s = sigma_t = Color x Density (HG or Mie);
- Volume Absorption: sigma_a = (1 - Color) x Density;
- Add Shader of Scatter + Absorption sums them.
The scene file holds grey extinction (density) and an RGB albedo; a chromatic
extinction is exported as its channel mean with a warning.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy

from .. import scene_schema as schema
from .errors import ExportError


def _value(node: bpy.types.Node, name: str, material: str, warnings: list[str]):
    socket = node.inputs[name]
    if socket.is_linked:
        warnings.append(f"material '{material}': '{node.name}' input '{name}' is linked; textures are not "
                        "supported, its unlinked value is used")
    value = socket.default_value
    return [float(c) for c in value[:3]] if hasattr(value, "__len__") else float(value)


def _clamp_g(g: float) -> float:
    """Cycles clamps the anisotropy to |g| <= 0.999 (the format's range), so this renders the same."""
    return max(-0.999, min(0.999, g))


def _density_source(node: bpy.types.Node, material: str, default_grid: str) -> tuple[str, float]:
    """(grid name, multiplier) driving a Volume Scatter/Absorption Density socket:
    an Attribute node, optionally through Math Multiply by a constant."""
    socket = node.inputs["Density"]
    if not socket.is_linked:
        raise ExportError(f"material '{material}': the Density of '{node.name}' is not driven by a grid; connect an "
                     f"Attribute node naming the grid (e.g. '{default_grid}'), or use Principled Volume")
    source = socket.links[0].from_node
    factor = 1.0
    if source.bl_idname == "ShaderNodeMath" and source.operation == "MULTIPLY":
        linked = [s for s in source.inputs[:2] if s.is_linked]
        constant = [s for s in source.inputs[:2] if not s.is_linked]
        if len(linked) == 1 and len(constant) == 1:
            factor = float(constant[0].default_value)
            source = linked[0].links[0].from_node
    if source.bl_idname != "ShaderNodeAttribute":
        raise ExportError(f"material '{material}': the Density of '{node.name}' comes from '{source.name}'; only an "
                     "Attribute node (optionally x a constant) is supported")
    return source.attribute_name, factor


def _principled(node, material, warnings):
    color = _value(node, "Color", material, warnings)
    density = _value(node, "Density", material, warnings)
    absorption_color = _value(node, "Absorption Color", material, warnings)
    g = _value(node, "Anisotropy", material, warnings)
    if node.inputs["Emission Strength"].default_value > 0.0 or node.inputs["Blackbody Intensity"].default_value > 0.0:
        warnings.append(f"material '{material}': emission and blackbody are not supported and are ignored")
    if node.inputs["Color Attribute"].default_value:
        warnings.append(f"material '{material}': the Color Attribute grid is not supported; the Color is used")
    grid = node.inputs["Density Attribute"].default_value or "density"
    sigma_s = [c * density for c in color]
    sigma_a = [max(1.0 - c, 0.0) * max(1.0 - math.sqrt(max(a, 0.0)), 0.0) * density
               for c, a in zip(color, absorption_color)]
    return grid, sigma_s, sigma_a, schema.Phase(type="henyey_greenstein", g=_clamp_g(g))


def _scatter(node, material, warnings, default_grid):
    grid, density = _density_source(node, material, default_grid)
    color = _value(node, "Color", material, warnings)
    if node.phase == "MIE":
        phase = schema.Phase(type="mie", diameter_um=_value(node, "Diameter", material, warnings))
    else:
        if node.phase != "HENYEY_GREENSTEIN":
            warnings.append(f"material '{material}': phase '{node.phase}' is not supported; exported as "
                            "Henyey-Greenstein with the node's Anisotropy")
        phase = schema.Phase(type="henyey_greenstein", g=_clamp_g(_value(node, "Anisotropy", material, warnings)))
    return grid, [c * density for c in color], phase


def _absorption(node, material, warnings, default_grid):
    grid, density = _density_source(node, material, default_grid)
    color = _value(node, "Color", material, warnings)
    return grid, [max(1.0 - c, 0.0) * density for c in color]


def _material_coefficients(obj: bpy.types.Object, warnings: list[str]):
    material = obj.active_material
    if material is None or not material.use_nodes or material.node_tree is None:
        raise ExportError(f"volume '{obj.name}' has no node material: give it a Principled Volume material")
    name = material.name
    tree = material.node_tree
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output
               and n.target in ("ALL", "CYCLES")]
    if not outputs or not outputs[0].inputs["Volume"].is_linked:
        raise ExportError(f"material '{name}' of volume '{obj.name}' has nothing connected to the output's Volume")
    node = outputs[0].inputs["Volume"].links[0].from_node
    if outputs[0].inputs["Surface"].is_linked:
        warnings.append(f"material '{name}': the Surface shader is ignored (only the volume is rendered)")
    kind = node.bl_idname
    if kind == "ShaderNodeVolumePrincipled":
        return _principled(node, name, warnings)
    if kind == "ShaderNodeVolumeScatter":
        grid, sigma_s, phase = _scatter(node, name, warnings, "density")
        return grid, sigma_s, [0.0, 0.0, 0.0], phase
    if kind == "ShaderNodeAddShader":
        parts = [s.links[0].from_node for s in node.inputs if s.is_linked]
        kinds = sorted(p.bl_idname for p in parts)
        if kinds == ["ShaderNodeVolumeAbsorption", "ShaderNodeVolumeScatter"]:
            scatter = next(p for p in parts if p.bl_idname == "ShaderNodeVolumeScatter")
            absorb = next(p for p in parts if p.bl_idname == "ShaderNodeVolumeAbsorption")
            grid, sigma_s, phase = _scatter(scatter, name, warnings, "density")
            grid_a, sigma_a = _absorption(absorb, name, warnings, grid)
            if grid_a != grid:
                raise ExportError(f"material '{name}': scattering reads grid '{grid}' but absorption reads '{grid_a}'; "
                             "use one density grid")
            return grid, sigma_s, sigma_a, phase
    raise ExportError(f"material '{name}': the Volume output is driven by '{node.name}' ({kind}), which RPNN does not "
                 "support; use Principled Volume, or Volume Scatter (+ Volume Absorption through Add Shader)")


def _grid_file(obj: bpy.types.Object, evaluated: bpy.types.Volume, folder: Path, index: int) -> str:
    """A VDB holding the grid: the original file at the current frame when the volume
    is an unmodified file, else the evaluated grids saved into the export folder."""
    original = obj.data
    if original.filepath and not obj.modifiers:
        path = bpy.path.abspath(evaluated.grids.frame_filepath or original.grids.frame_filepath,
                                library=original.library)
        if path and Path(path).is_file():
            return path
    path = folder / f"volume_{index}.vdb"
    if not evaluated.grids.save(str(path)):
        raise ExportError(f"volume '{obj.name}': could not save its evaluated grids to '{path}' "
                     f"({evaluated.grids.error_message or 'unknown error'})")
    return str(path)


def export_volume(obj: bpy.types.Object, depsgraph: bpy.types.Depsgraph, folder: Path, index: int,
                  warnings: list[str]) -> schema.Volume:
    grid_name, sigma_s, sigma_a, phase = _material_coefficients(obj, warnings)
    evaluated = obj.evaluated_get(depsgraph).data
    evaluated.grids.load()
    if not evaluated.grids.is_loaded:
        raise ExportError(f"volume '{obj.name}': its grids could not be loaded ({evaluated.grids.error_message}); "
                     "check the VDB file path")
    grid = evaluated.grids.get(grid_name)
    if grid is None:
        names = ", ".join(g.name for g in evaluated.grids) or "none"
        raise ExportError(f"volume '{obj.name}' has no grid named '{grid_name}' (it has: {names}); set the material's "
                     "Density Attribute (or Attribute node) to one of them")
    if grid.data_type != "FLOAT":
        raise ExportError(f"volume '{obj.name}': grid '{grid_name}' is {grid.data_type}, not a float grid")
    sigma_t = [s + a for s, a in zip(sigma_s, sigma_a)]
    extinction = sum(sigma_t) / 3.0
    if max(sigma_t) - min(sigma_t) > 1e-6 * max(max(sigma_t), 1e-12):
        warnings.append(f"volume '{obj.name}': its extinction differs per colour channel {sigma_t}; RPNN uses one "
                        f"extinction ({extinction:.4g}), so colours will differ from Cycles")
    albedo = tuple(s / t if t > 0.0 else 0.0 for s, t in zip(sigma_s, sigma_t))
    return schema.Volume(
        name=obj.name,
        vdb=_grid_file(obj, evaluated, folder, index),
        grid=grid_name,
        index_to_world=schema.matrix(obj.matrix_world @ grid.matrix_object),
        object_to_world=schema.matrix(obj.matrix_world),
        density=extinction,
        space=obj.data.render.space.lower(),
        albedo=albedo,
        phase=phase,
    )
