"""PCK of a stage-2 model with its keypoint map against the same model with stage 1's keypoint vertices.

Usage: python docs/table1/quad_cpu_kp/keypoint_source.py MODEL OUT.json (test sets /work/exp/q997, q998, q999)."""
import json
import sys

from vmr.model.evaluate import EvaluateConfig, evaluate
from vmr.model.io import load_model

model_path, out = sys.argv[1], sys.argv[2]
cfg = EvaluateConfig(renderer="drjit", chamfer_every=0)
model = load_model(model_path)
faces, bary, verts = model.keypoint_faces, model.keypoint_barycentrics, model.keypoint_vertices
res = {}
for s in (997, 998, 999):
    for source in ("map", "vertices"):
        if source == "map":
            model.set_keypoint_map(faces, bary)
        else:
            model.set_keypoint_vertices(verts)  # clears the map's points
        assert model.keypoint_source == source
        r = evaluate(model, f"/work/exp/q{s}", cfg, progress=False)
        res[f"{s}_{source}"] = {k: {"images": v["images"], "iou": v["iou"], "pck": v["pck"]} for k, v in r["groups"].items()}
        print(s, source, {k: (round(v["iou"], 3), round(v["pck"], 3)) for k, v in r["groups"].items()}, flush=True)
json.dump({"model": model_path, "results": res}, open(out, "w"), indent=1)
