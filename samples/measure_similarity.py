"""How far the similarity relation (g -> 0, extinction x (1 - g), albedo 1) is from the
true L_i: the best a g = 0 network could do with it, at the same training-style points.

    python samples/measure_similarity.py [--points 64] [--paths 512]

Prints, per cloud size and g, the ratio of the similarity L_i to the true one (mean over
points) and the RMS of the per-point log ratio (docs/rpnn.md, "Conditioning").
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from rpnn.lights import Sun, pack_suns
from rpnn.neural.datagen import DatagenConfig, _cloud, _random_directions, _sample_points
from rpnn.phase import henyey_greenstein
from rpnn.process import set_threads
from rpnn.scene.build import RenderScene
from rpnn.tracing.inscatter import estimate_inscattered


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=64)
    parser.add_argument("--paths", type=int, default=512)
    args = parser.parse_args()
    set_threads(1)
    for size in (30.0, 300.0):
        for g in (0.6, 0.857):
            config = DatagenConfig(points_per_shard=args.points, cloud_size_mfp=(size, size), albedo=1.0,
                                   phase_g=g, max_bounces=16384)
            rng = np.random.default_rng(11)
            true = _cloud(config, rng)
            scene = RenderScene([true], np.zeros((0, 7)), np.zeros(3), camera=None)
            points, view = _sample_points(scene, args.points, rng, 11, 1)
            suns = np.stack([pack_suns([Sun(-l, np.ones(3), 0.0)]) for l in _random_directions(rng, len(points))])
            similar = dataclasses.replace(true, extinction=true.extinction * (1.0 - g), phase=henyey_greenstein(0.0))
            estimates = []
            for medium in (true, similar):
                estimate = estimate_inscattered(RenderScene([medium], np.zeros((0, 7)), np.zeros(3), camera=None),
                                                points, view, np.tile(medium.phase, (len(points), 1)), 16384,
                                                seed=3, relative_half_width=None, max_samples=args.paths,
                                                point_suns=suns)
                estimates.append(estimate.mean.mean(axis=1))
            exact, approx = estimates
            log_ratio = np.log((approx + 1e-6) / (exact + 1e-6))
            print(json.dumps({"size_mfp": size, "g": g, "mean_ratio": float(approx.mean() / exact.mean()),
                              "rms_log_ratio": float(np.sqrt(np.mean(log_ratio ** 2))), "points": len(points),
                              "paths": args.paths}), flush=True)


if __name__ == "__main__":
    main()
