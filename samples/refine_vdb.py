"""Write a density grid refined 2^N x: the same trilinear field on smaller voxels.

    .venv/bin/python samples/refine_vdb.py IN.vdb OUT.vdb [--grid density] [--times 2]

Cycles renders dense clouds of coarse voxels brighter than their trilinear field
(docs/benchmarks.md, "Dense clouds of coarse voxels"); on a refined grid it agrees with
our path tracer. Each refinement halves the voxel size and puts every new voxel at the
trilinear value of the old grid there (rpnn.cycles.fine_grid.refined_grid), so our
renders do not change. `rpnn bench chart` refines Cycles' copy of its scenes itself.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rpnn.cycles.fine_grid import refined_grid
from rpnn.errors import RpnnError
from rpnn.volume.grid import voxel_size
from rpnn.volume.vdb import read_float_grid, write_float_grid


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--grid", default="density")
    parser.add_argument("--times", type=int, default=2, help="refinements, each halving the voxel size")
    args = parser.parse_args(argv)
    try:
        grid = read_float_grid(args.source, args.grid)
        fine = refined_grid(grid, args.times)
        write_float_grid(args.output, args.grid, fine.values, index_min=fine.index_min,
                         index_to_file=fine.index_to_file)
    except RpnnError as exc:
        print(f"refine_vdb: error: {exc}", file=sys.stderr)
        return 1
    print(f"refine_vdb: {grid.values.shape} -> {fine.values.shape} voxels of {voxel_size(fine.index_to_file):g}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
