"""Auto's predicted seconds against measured, one thread."""
import json, sys, time, tempfile
from pathlib import Path
from rpnn.process import use_kernel_cache_of_these_sources, set_threads, tune_for_rendering
use_kernel_cache_of_these_sources(); tune_for_rendering(); set_threads(1)
from rpnn import auto
from rpnn.bench.common import scene_copy
from rpnn.neural.model_io import load_model
from rpnn.neural.renderer import render_rpnn
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
tmp = Path(tempfile.mkdtemp())
for name, edits, spp in [("thin", {}, 64), ("medium", {}, 64), ("medium", {"density": 75.0}, 64), ("dense", {}, 64), ("medium", {}, 256)]:
    path = scene_copy(Path("samples/bench") / f"{name}.json", 64, tmp, f"{name}.json")
    data = json.loads(path.read_text()); data["volumes"][0].update(edits); path.write_text(json.dumps(data))
    sf = load_scene_file(path); sc = build_render_scene(sf)
    auto.choose(sf, sc, spp, sf.render.max_bounces)
    t = time.perf_counter(); c = auto.choose(sf, sc, spp, sf.render.max_bounces); pilot = time.perf_counter() - t
    pt, rp = c.candidates
    render_path_traced(sc, 1, 0, sf.render.max_bounces)
    measured_pt = min(render_path_traced(sc, pt.samples, 1, sf.render.max_bounces).seconds for _ in range(2))
    measured_rp = None
    if rp.refused is None:
        m = load_model(rp.model); render_rpnn(sc, m, 1, 0, explicit_bounces=rp.explicit_bounces)
        measured_rp = min(render_rpnn(sc, m, rp.samples, 1, explicit_bounces=rp.explicit_bounces).seconds for _ in range(2))
    print(json.dumps({"scene": name, "edits": edits, "request_spp": spp, "pilot_seconds": round(pilot, 3),
                      "chosen": c.chosen.method, "pt_samples": pt.samples, "pt_predicted": round(pt.seconds, 3), "pt_measured": round(measured_pt, 3),
                      "rpnn": None if rp.refused else {"model": rp.model.stem, "samples": rp.samples, "bounces": rp.explicit_bounces,
                               "predicted": round(rp.seconds, 3), "measured": round(measured_rp, 3)}}), flush=True)
