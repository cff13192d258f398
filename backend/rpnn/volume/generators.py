"""Procedural cloud generators behind one registry: name -> parameters with their
documented ranges -> a density grid. Datagen, the benchmarks and the samples draw
clouds only through `GENERATORS`; `HELD_OUT` never makes training data.

Grids follow rpnn.volume.procedural: they span [-1, 1]^3, axis 2 is up, values are
float32 in [0, 1] with an empty border layer, deterministic per (resolution, seed,
parameters). Shapes and ranges: docs/volumes.md, "Cloud generators".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from .procedural import CloudShape, cumulus


@dataclass(frozen=True)
class Parameter:
    low: float
    high: float
    default: float
    meaning: str
    integer: bool = False

    def draw(self, rng: np.random.Generator) -> float | int:
        """Uniform over [low, high] (integers: each of low..high equally likely)."""
        if self.integer:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class Generator:
    name: str
    description: str
    parameters: dict[str, Parameter]
    build: Callable[[int, int, dict], np.ndarray]  # (resolution, seed, parameters) -> density

    def defaults(self) -> dict[str, float | int]:
        return {k: (int(p.default) if p.integer else p.default) for k, p in self.parameters.items()}

    def draw(self, rng: np.random.Generator) -> dict[str, float | int]:
        """Random parameters, each uniform over its range, drawn in declaration order."""
        return {k: p.draw(rng) for k, p in self.parameters.items()}

    def make(self, resolution: int, seed: int, **parameters: float) -> np.ndarray:
        """A float32 (resolution,)*3 grid in [0, 1]; parameters left out take their defaults."""
        unknown = sorted(set(parameters) - set(self.parameters))
        if unknown:
            raise ValueError(f"generator '{self.name}' has no parameter {', '.join(unknown)} "
                             f"(it has {', '.join(self.parameters)})")
        for key, value in parameters.items():
            p = self.parameters[key]
            if not p.low <= value <= p.high:
                raise ValueError(f"generator '{self.name}': {key} = {value} is outside its range "
                                 f"[{p.low:g}, {p.high:g}]")
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(1)  # as rpnn.volume.procedural.cumulus: reproducible grids
        try:
            density = self.build(resolution, seed, {**self.defaults(), **parameters})
        finally:
            torch.set_num_threads(previous_threads)
        return _finish(density)

    def random(self, rng: np.random.Generator, resolution: int) -> np.ndarray:
        """A cloud with random parameters and seed, both drawn from `rng`."""
        parameters = self.draw(rng)
        return self.make(resolution, int(rng.integers(1 << 31)), **parameters)


def _finish(density: np.ndarray) -> np.ndarray:
    out = np.clip(density.astype(np.float32), 0.0, 1.0)
    out[[0, -1], :, :] = 0.0
    out[:, [0, -1], :] = 0.0
    out[:, :, [0, -1]] = 0.0
    return out


def _coordinates(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    axis = torch.linspace(-1.0, 1.0, n)
    return torch.meshgrid(axis, axis, axis, indexing="ij")


def _smoothstep(t: torch.Tensor) -> torch.Tensor:
    t = t.clamp(0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def lattice_noise(p: torch.Tensor, rng: np.random.Generator, gradient: bool = False) -> torch.Tensor:
    """Noise at points p (..., 3) in lattice units, about [-1, 1]: value noise (random
    values at the integer lattice points) or, with `gradient`, Perlin gradient noise
    (random unit gradients g, the noise sum_c w_c g_c . (p - c)), both interpolated with
    the quintic fade of improved Perlin noise. One grid_sample does it: trilinear
    weights at floor(p) + fade(frac(p)) are the fade weights, and the gradient sum is
    interp(g) . p - interp(g . c)."""
    flat = p.reshape(-1, 3)
    lo = torch.floor(flat.min(dim=0).values)
    q = flat - lo
    size = [int(n) + 2 for n in torch.floor(q.max(dim=0).values)]
    base = torch.floor(q)
    f = q - base
    faded = base + f * f * f * (f * (f * 6.0 - 15.0) + 10.0)
    if gradient:
        g = rng.normal(size=(*size, 3))
        g /= np.linalg.norm(g, axis=-1, keepdims=True)
        corners = np.stack(np.meshgrid(*[np.arange(n) for n in size], indexing="ij"), axis=-1)
        lattice = np.concatenate([g, (g * corners).sum(axis=-1, keepdims=True)], axis=-1)
    else:
        lattice = rng.uniform(-1.0, 1.0, (*size, 1))
    lattice = torch.from_numpy(np.moveaxis(lattice, -1, 0).astype(np.float32))[None]
    scale = torch.tensor([2.0 / (n - 1) for n in size])
    grid = (faded * scale - 1.0).flip(-1).reshape(1, -1, 1, 1, 3)  # grid_sample: (z, y, x) -> (D, H, W)
    sampled = torch.nn.functional.grid_sample(lattice, grid, mode="bilinear", padding_mode="border",
                                              align_corners=True)[0, :, :, 0, 0]
    if gradient:
        value = 1.6 * ((sampled[:3].T * q).sum(dim=-1) - sampled[3])  # peaks near +-0.6 before scaling
    else:
        value = sampled[0]
    return value.reshape(p.shape[:-1])


def fbm(p: torch.Tensor, octaves: int, rng: np.random.Generator, roughness: float = 0.5,
        gradient: bool = False) -> torch.Tensor:
    """Fractal sum of `octaves` noise layers, frequency doubling and amplitude times
    `roughness` per octave, each on its own lattice; normalised to about [-1, 1]."""
    total = torch.zeros(p.shape[:-1])
    amplitude, norm = 1.0, 0.0
    for octave in range(octaves):
        total += amplitude * lattice_noise(p * 2.0 ** octave, rng, gradient)
        norm += amplitude
        amplitude *= roughness
    return total / norm


def _cumulus(resolution: int, seed: int, q: dict) -> np.ndarray:
    radius = (q["radius_min"], q["radius_min"] + q["radius_range"])
    shape = CloudShape(resolution=resolution, blobs=q["blobs"], spread=q["spread"], radius=radius,
                       base_height=q["base_height"], noise_amplitude=q["noise_amplitude"],
                       noise_octaves=q["noise_octaves"], edge_softness=q["edge_softness"])
    return cumulus(shape, seed)


def _where(mask: torch.Tensor, p: torch.Tensor, noise: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
    """noise(p) where `mask` holds, 0 elsewhere: noise costs most of a generator's time
    and is needed only where the shape can have density."""
    out = torch.zeros(mask.shape)
    if bool(mask.any()):
        out[mask] = noise(p[mask])
    return out


def _stratus(resolution: int, seed: int, q: dict) -> np.ndarray:
    """A flat sheet: a layer with undulating top and base, soft rounded-box edges,
    broken up by horizontally stretched noise."""
    rng = np.random.default_rng(seed)
    x, y, z = _coordinates(resolution)
    plane = torch.stack([x[:, :, :1], y[:, :, :1], torch.zeros_like(x[:, :, :1])], dim=-1)
    half = 0.5 * q["thickness"]
    top = q["height"] + half + q["undulation"] * fbm(plane * 3.0, 3, rng)
    bottom = q["height"] - half + 0.4 * q["undulation"] * fbm(plane * 3.0, 2, rng)
    inside = torch.minimum(z - bottom, top - z) / half  # 1 at mid-layer, 0 at its surfaces
    corner = 0.25
    box = torch.sqrt(torch.clamp(x.abs() - (q["extent"] - corner), min=0.0) ** 2 +
                     torch.clamp(y.abs() - (q["extent"] - corner), min=0.0) ** 2)
    horizontal = (corner - box + 0.15 * fbm(plane * 2.0, 2, rng)) / corner
    shape = torch.minimum(inside, horizontal)
    p = torch.stack([x * 4.0, y * 4.0, z * 10.0], dim=-1)  # lumps wider than they are tall
    field = shape + q["breakup"] * _where(shape > -q["breakup"], p, lambda pts: fbm(pts, q["noise_octaves"], rng))
    return _smoothstep(field / q["edge_softness"]).numpy()


def _add_sphere(field: torch.Tensor, cx: float, cy: float, cz: float, radius: float) -> None:
    """field = max(field, 1 - distance / radius) in place, on the box where that exceeds
    -1 (the least a field starts at): the same as over the whole grid, far cheaper."""
    n = field.shape[0]
    box = []
    for c in (cx, cy, cz):
        lo = max(0, int(math.floor((c - 2.0 * radius + 1.0) * 0.5 * (n - 1))))
        hi = min(n, int(math.ceil((c + 2.0 * radius + 1.0) * 0.5 * (n - 1))) + 1)
        if lo >= hi:
            return
        box.append(slice(lo, hi))
    axis = torch.linspace(-1.0, 1.0, n)
    x, y, z = (axis[b] for b in box)
    distance = torch.sqrt((x[:, None, None] - cx) ** 2 + (y[None, :, None] - cy) ** 2 + (z[None, None, :] - cz) ** 2)
    region = field[box[0], box[1], box[2]]
    field[box[0], box[1], box[2]] = torch.maximum(region, 1.0 - distance / radius)


def _towering(resolution: int, seed: int, q: dict) -> np.ndarray:
    """A cumulus congestus: blobs stacked into a tall, tapering, slightly leaning tower
    on a flat base, each topped by smaller billows (the cauliflower surface); with
    `anvil` > 0 a flat spreading top (a cumulonimbus)."""
    rng = np.random.default_rng(seed)
    x, y, z = _coordinates(resolution)
    base = -0.85
    lean = rng.normal(0.0, 0.08, 2)
    field = torch.full(x.shape, -1.0)
    for _ in range(q["blobs"]):
        t = float(rng.uniform(0.0, 1.0))
        radius = q["width"] * (1.0 - q["taper"] * t) * float(rng.uniform(0.7, 1.1))
        cx, cy = rng.normal(0.0, 0.35 * q["width"], 2) + lean * t
        cz = min(base + radius * 0.9 + t * (q["height"] - 1.6 * radius), base + q["height"] - radius)
        _add_sphere(field, float(cx), float(cy), cz, radius)
        for _ in range(q["billows"]):
            d = rng.normal(size=3)
            d[2] = abs(d[2]) + 0.3  # on the upper side
            d /= np.linalg.norm(d)
            small = radius * float(rng.uniform(0.3, 0.5))
            centre = np.array([cx, cy, cz]) + d * (radius - 0.4 * small)
            _add_sphere(field, float(centre[0]), float(centre[1]), min(float(centre[2]), base + q["height"] - small),
                        small)
    if q["anvil"] > 0.0:
        top = base + q["height"]
        reach = q["width"] * (1.0 + 1.2 * q["anvil"])
        depth = 0.06 + 0.08 * q["anvil"]
        ax, ay = lean
        ellipsoid = torch.sqrt(((x - ax) / reach) ** 2 + ((y - ay) / reach) ** 2 + ((z - top + depth) / depth) ** 2)
        field = torch.maximum(field, 1.0 - ellipsoid)
    field = field - torch.clamp((base - z) * 8.0, min=0.0)
    weight = torch.clamp(field + 0.5, 0.0, 1.0)  # erosion fades out away from the surface
    p = torch.stack([x, y, z], dim=-1) * 3.0
    field = field + q["noise_amplitude"] * weight * _where(field > -q["noise_amplitude"], p,
                                                           lambda pts: fbm(pts, q["noise_octaves"], rng))
    return _smoothstep(field / q["edge_softness"]).numpy()


def _wisps(resolution: int, seed: int, q: dict) -> np.ndarray:
    """Cirrus-like streaks: thin ribbons where a noise stretched along the wind crosses
    zero, bent by a slow warp, inside a thin high layer that fades toward its edges."""
    rng = np.random.default_rng(seed)
    x, y, z = _coordinates(resolution)
    wind = math.radians(q["wind"])
    u = math.cos(wind) * x + math.sin(wind) * y
    v = -math.sin(wind) * x + math.cos(wind) * y
    # The slow warp and the layer's tilt, from a coarse grid: they vary over half the grid.
    coarse = max(8, resolution // 4)
    cu, cv, cz = (torch.nn.functional.interpolate(c[None, None], size=(coarse,) * 3, mode="trilinear",
                                                  align_corners=True) for c in (u, v, z))
    slow = torch.stack([cu, cv, cz], dim=-1)[0, 0] * 1.5
    bend = torch.stack([fbm(slow, 2, rng), fbm(slow, 2, rng)])
    bend = torch.nn.functional.interpolate(bend[None], size=(resolution,) * 3, mode="trilinear",
                                           align_corners=True)[0]
    v = v + q["curl"] * bend[0]
    altitude = q["altitude"] + 0.3 * q["layer_thickness"] * bend[1]
    layer = 1.0 - ((z - altitude) / (0.5 * q["layer_thickness"])) ** 2
    fade = torch.clamp(1.0 - (torch.sqrt(x ** 2 + y ** 2) / q["coverage"]) ** 4, min=0.0)
    envelope = _smoothstep(layer * 2.0) * fade
    across = 3.0
    p = torch.stack([u * across / q["stretch"], v * across, (z - altitude) * across], dim=-1)
    noise = _where(envelope > 0.0, p, lambda pts: fbm(pts, q["noise_octaves"], rng))
    ridge = 1.0 - noise.abs() / q["strand_width"]
    strength = 0.6 + 0.4 * _where(envelope > 0.0, torch.stack([u, v, z], dim=-1) * 2.0, lambda pts: fbm(pts, 2, rng))
    return (_smoothstep(ridge * 2.0) * envelope * strength).numpy()


def _noise(resolution: int, seed: int, q: dict) -> np.ndarray:
    """What an artist builds in Blender's shader editor: a Noise Texture (Perlin fBm with
    Detail, Roughness, Distortion) times a spherical gradient squashed vertically, through
    a Color Ramp (linear from `threshold` to `threshold` + `ramp_width`)."""
    rng = np.random.default_rng(seed)
    x, y, z = _coordinates(resolution)
    r = torch.sqrt(x ** 2 + y ** 2 + (z / q["squash"]) ** 2) / q["falloff_radius"]
    gradient = torch.clamp(1.0 - r, 0.0, 1.0)
    inside = gradient > q["threshold"] / 1.5  # the Noise Texture's factor stays below about 1.5

    def texture(p: torch.Tensor) -> torch.Tensor:
        if q["distortion"] > 0.0:
            p = p + q["distortion"] * torch.stack([fbm(p, 2, rng, gradient=True) for _ in range(3)], dim=-1)
        return 0.5 + 0.5 * fbm(p, q["detail"], rng, roughness=q["roughness"], gradient=True)

    fac = _where(inside, torch.stack([x, y, z], dim=-1) * q["scale"], texture)
    return torch.clamp((fac * gradient - q["threshold"]) / q["ramp_width"], 0.0, 1.0).numpy()


GENERATORS: dict[str, Generator] = {g.name: g for g in [
    Generator("cumulus", "billowy cumulus: blobs on a flat base with a domed top, eroded by fractal noise", {
        # Declared in the order rpnn datagen has always drawn them (training data stays the same).
        "radius_min": Parameter(0.1, 0.25, 0.25, "smallest blob radius (grid units; the grid spans 2)"),
        "blobs": Parameter(3, 24, 16, "number of blobs", integer=True),
        "spread": Parameter(0.1, 0.4, 0.3, "standard deviation of the blob centres' horizontal scatter"),
        "radius_range": Parameter(0.1, 0.35, 0.25, "largest minus smallest blob radius"),
        "base_height": Parameter(-0.6, -0.2, -0.45, "height of the flat base"),
        "noise_amplitude": Parameter(0.1, 0.5, 0.35, "erosion by fractal noise"),
        "noise_octaves": Parameter(2, 5, 5, "noise octaves", integer=True),
        "edge_softness": Parameter(0.05, 0.3, 0.12, "width of the density ramp at the surface"),
    }, _cumulus),
    Generator("stratus", "flat stratus sheet: a thin layer with an undulating top, broken up by noise", {
        "thickness": Parameter(0.06, 0.25, 0.16, "layer depth (grid units)"),
        "extent": Parameter(0.7, 0.9, 0.8, "half-width of the sheet"),
        "height": Parameter(-0.3, 0.3, 0.0, "height of the layer's middle"),
        "undulation": Parameter(0.02, 0.08, 0.05, "height variation of the top"),
        "breakup": Parameter(0.1, 0.6, 0.3, "noise erosion (gaps and lumps)"),
        "noise_octaves": Parameter(2, 5, 4, "noise octaves", integer=True),
        "edge_softness": Parameter(0.2, 0.6, 0.35, "density ramp, in units of the half-thickness"),
    }, _stratus),
    Generator("towering", "cumulus congestus / cumulonimbus: a tall tapering tower, optionally an anvil", {
        "height": Parameter(1.2, 1.7, 1.5, "top above the base (grid units)"),
        "width": Parameter(0.25, 0.4, 0.32, "blob radius at the base"),
        "blobs": Parameter(10, 30, 20, "number of blobs", integer=True),
        "taper": Parameter(0.0, 0.5, 0.3, "radius lost toward the top (fraction)"),
        "billows": Parameter(0, 6, 3, "small blobs on the upper side of each blob", integer=True),
        "anvil": Parameter(0.0, 1.0, 0.0, "0: congestus; above: a flat top reaching (1 + 1.2 anvil) x width"),
        "noise_amplitude": Parameter(0.1, 0.4, 0.25, "erosion by fractal noise"),
        "noise_octaves": Parameter(3, 5, 5, "noise octaves", integer=True),
        "edge_softness": Parameter(0.05, 0.2, 0.1, "width of the density ramp at the surface"),
    }, _towering),
    Generator("wisps", "cirrus-like wisps: thin streaks along the wind in a thin layer", {
        "altitude": Parameter(-0.2, 0.4, 0.2, "height of the layer's middle"),
        "layer_thickness": Parameter(0.15, 0.4, 0.25, "layer depth (grid units)"),
        "wind": Parameter(0.0, 180.0, 30.0, "streak direction, degrees from +x toward +y"),
        "stretch": Parameter(3.0, 8.0, 5.0, "streak length over width"),
        "strand_width": Parameter(0.04, 0.12, 0.07, "streak width (fraction of the noise range)"),
        "coverage": Parameter(0.5, 0.9, 0.75, "horizontal radius of the patch"),
        "curl": Parameter(0.0, 0.5, 0.25, "bending of the streaks"),
        "noise_octaves": Parameter(2, 4, 3, "noise octaves", integer=True),
    }, _wisps),
    Generator("noise", "a Blender-style noise volume: Perlin fBm x spherical gradient through a color ramp", {
        "scale": Parameter(1.5, 4.0, 2.5, "Noise Texture Scale (over object coordinates -1..1)"),
        "detail": Parameter(2, 6, 4, "Noise Texture Detail (octaves)", integer=True),
        "roughness": Parameter(0.4, 0.7, 0.55, "Noise Texture Roughness"),
        "distortion": Parameter(0.0, 0.6, 0.2, "Noise Texture Distortion"),
        "threshold": Parameter(0.2, 0.35, 0.27, "Color Ramp black point"),
        "ramp_width": Parameter(0.05, 0.25, 0.12, "Color Ramp black to white"),
        "falloff_radius": Parameter(0.7, 0.95, 0.9, "radius of the spherical gradient"),
        "squash": Parameter(0.4, 1.0, 0.6, "vertical over horizontal radius of the gradient"),
    }, _noise),
]}

# The generator kept out of training: validation measures clouds of a kind never seen,
# made the way an artist makes one in Blender.
HELD_OUT = "noise"
TRAINING_GENERATORS = tuple(name for name in GENERATORS if name != HELD_OUT)


def split_generators(training: tuple[str, ...] | list[str], held_out: tuple[str, ...] | list[str],
                     split: str) -> tuple[str, ...]:
    """The generators a datagen split draws from: the training split `training` only,
    the validation split those and `held_out`; unknown names or a held-out generator
    in `training` are refused."""
    names = tuple(training) + tuple(held_out)
    unknown = [n for n in names if n not in GENERATORS]
    if unknown:
        raise ValueError(f"unknown cloud generator {', '.join(unknown)} (known: {', '.join(GENERATORS)})")
    overlap = sorted(set(training) & set(held_out))
    if overlap:
        raise ValueError(f"generator {', '.join(overlap)} is both held out and used for training")
    if not training:
        raise ValueError("no cloud generator for training")
    return tuple(training) if split == "train" else tuple(dict.fromkeys(names))
