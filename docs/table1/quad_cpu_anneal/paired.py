"""Paired per-image comparison of two vmr evaluate JSONs on the same test set: mean difference and its standard error."""

import json
import math
import sys

a, b = (json.load(open(p)) for p in sys.argv[1:3])
held = set(a["held_out_assets"])
for group in ("held_out", "seen"):
    rows = [(x, y) for x, y in zip(a["images"], b["images"]) if (x["asset"] in held) == (group == "held_out")]
    assert all(x["id"] == y["id"] for x, y in rows)
    for key in ("iou", "chamfer"):
        d = [
            (x[key]["symmetric"] - y[key]["symmetric"]) if key == "chamfer" else x[key] - y[key]
            for x, y in rows
            if (x[key] is not None and y[key] is not None)
        ]
        if len(d) < 2:
            print(f"{group:8s} {key:8s} n={len(d)}: too few images scored by both for a standard error")
            continue
        m = sum(d) / len(d)
        se = math.sqrt(sum((v - m) ** 2 for v in d) / (len(d) - 1) / len(d))
        wins = sum(v < 0 for v in d) if key == "chamfer" else sum(v > 0 for v in d)
        print(f"{group:8s} {key:8s} n={len(d)} mean(A-B)={m:+.4f} se={se:.4f} A better on {wins}")
