"""Measure RPNN models against converged path-traced references over albedo and g.

    python samples/eval_conditioning.py references OUT [--samples 1024]
    python samples/eval_conditioning.py rpnn OUT --model NAME=PATH ... [--samples 64]

`references` writes each case's scene (a bench cloud of samples/bench with the case's
albedo and Henyey-Greenstein g, max_bounces 16384) and its path-traced reference into
OUT; `rpnn` renders every case with each model (`shipped` = the catalogue's choice)
at the renderer's default settings and prints mean ratio, relMSE and HDR-FLIP against
the reference, one JSON line per case and model (refusals named as such). Resumable:
existing renders are kept. Used for docs/rpnn.md, "Conditioning".
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent / "bench"
RPNN = Path(sys.executable).with_name("rpnn")
# (bench scene, albedo, g): the albedo ladder at the clouds' g, then g at albedo 1.
CASES = [("medium", 1.0, 0.857), ("medium", 0.99, 0.857), ("medium", 0.9, 0.857), ("medium", 1.0, 0.6),
         ("medium", 1.0, 0.0), ("dense", 1.0, 0.857), ("dense", 0.99, 0.857), ("thin", 1.0, 0.857)]
MAX_BOUNCES = 16384


def case_name(scene: str, albedo: float, g: float) -> str:
    return f"{scene}-a{albedo:g}-g{g:g}"


def write_case(out: Path, scene: str, albedo: float, g: float) -> Path:
    description = json.loads((BENCH / f"{scene}.json").read_text())
    volume = description["volumes"][0]
    volume["vdb"] = str((BENCH / volume["vdb"]).resolve())
    volume["albedo"] = [albedo] * 3
    volume["phase"] = {"type": "henyey_greenstein", "g": g}
    description["render"]["max_bounces"] = MAX_BOUNCES
    path = out / f"{case_name(scene, albedo, g)}.json"
    path.write_text(json.dumps(description, indent=2) + "\n")
    return path


def render(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([str(RPNN), "render", *args, "--progress", "none", "--threads", "1"],
                          capture_output=True, text=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("references", "rpnn"))
    parser.add_argument("out", type=Path)
    parser.add_argument("--samples", type=int)
    parser.add_argument("--model", action="append", default=[], help="NAME=PATH, or shipped")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for scene, albedo, g in CASES:
        name = case_name(scene, albedo, g)
        scene_path = write_case(args.out, scene, albedo, g)
        reference = args.out / f"{name}.reference.exr"
        if args.what == "references":
            if not reference.exists():
                done = render([str(scene_path), "-o", str(reference), "--method", "path_trace",
                               "--samples", str(args.samples or 1024), "--seed", "7"])
                print(json.dumps({"case": name, "reference": str(reference), "rc": done.returncode,
                                  "stderr": done.stderr.strip()[-300:]}), flush=True)
            continue
        if not reference.exists():
            print(json.dumps({"case": name, "skipped": "no reference yet"}), flush=True)
            continue
        for entry in args.model:
            model, _, path = entry.partition("=")
            image = args.out / f"{name}.{model}.exr"
            extra = [] if model == "shipped" else ["--model", path]
            done = render([str(scene_path), "-o", str(image), "--method", "rpnn", "--samples",
                           str(args.samples or 64), *extra]) if not image.exists() else None
            if done is not None and done.returncode != 0:
                print(json.dumps({"case": name, "model": model, "refused": done.stderr.strip()[-300:]}), flush=True)
                continue
            compared = subprocess.run([str(RPNN), "compare", str(image), str(reference), "--json"],
                                      capture_output=True, text=True, check=True)
            warned = [line for line in (done.stderr if done else "").splitlines() if "warning" in line]
            print(json.dumps({"case": name, "model": model, **json.loads(compared.stdout), "warnings": warned}),
                  flush=True)


if __name__ == "__main__":
    main()
