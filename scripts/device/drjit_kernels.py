"""Dr.Jit's own log of one warm rasterize + backward call: every kernel it launches, with its
size, op count and code-generation time (``jit=``), to see where host time goes.

    python scripts/device/drjit_kernels.py --device cuda --case sphere1280-b8-128
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import drjit as dr  # noqa: E402

import renderers  # noqa: E402
from vmr_bench import cases as C  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cuda")
    p.add_argument("--case", default="sphere1280-b8-128")
    a = p.parse_args()
    (spec,) = C.select(C.standard_specs(device=a.device), a.case)
    case = C.build(spec, device=a.device)
    fv = case.face_vertices.detach().clone().requires_grad_(True)
    tex = case.textures.detach().clone().requires_grad_(True)
    for i in range(3):
        if i == 2:
            dr.set_log_level(dr.LogLevel.Info)
            print("== forward", flush=True)
        rgba = renderers.rasterize(fv, tex, case.settings, renderer="drjit")
        loss = ((rgba - case.target) ** 2).sum()
        if i == 2:
            print("== backward", flush=True)
        loss.backward()
    dr.sync_thread()
    dr.set_log_level(dr.LogLevel.Warn)


if __name__ == "__main__":
    main()
