"""Does Auto's choice deliver the requested error? relMSE against a 1024-spp reference."""
import json, sys, time, tempfile
from pathlib import Path
from rpnn.process import use_kernel_cache_of_these_sources, set_threads, tune_for_rendering
use_kernel_cache_of_these_sources(); tune_for_rendering(); set_threads(1)
from rpnn import auto
from rpnn.bench.common import scene_copy
from rpnn.compare import relmse, hdr_flip
from rpnn.neural.model_io import load_model
from rpnn.neural.renderer import render_rpnn
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
tmp = Path(tempfile.mkdtemp())
for name, edits in [("medium", {}), ("medium", {"density": 75.0}), ("thin", {})]:
    path = scene_copy(Path("samples/bench") / f"{name}.json", 48, tmp, f"{name}.json")
    data = json.loads(path.read_text()); data["volumes"][0].update(edits); path.write_text(json.dumps(data))
    sf = load_scene_file(path); sc = build_render_scene(sf)
    ref = render_path_traced(sc, 1024, 10_000, sf.render.max_bounces).rgba
    for spp in (16, 64):
        c = auto.choose(sf, sc, spp, sf.render.max_bounces)
        pt, rp = c.candidates
        img_pt = render_path_traced(sc, spp, 1, sf.render.max_bounces).rgba
        out = {"scene": name, "edits": edits, "request_spp": spp, "target_relmse": round(c.target_relmse, 5),
               "chosen": c.chosen.method, "pt_relmse": round(relmse(img_pt, ref), 5), "pt_flip": round(hdr_flip(img_pt, ref), 4)}
        if rp.refused is None:
            m = load_model(rp.model)
            img = render_rpnn(sc, m, rp.samples, 1, explicit_bounces=rp.explicit_bounces).rgba
            out.update(rpnn_samples=rp.samples, rpnn_relmse=round(relmse(img, ref), 5), rpnn_flip=round(hdr_flip(img, ref), 4))
        print(json.dumps(out), flush=True)
