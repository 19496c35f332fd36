"""Where one rasterize call's time goes on a GPU: wall time, GPU kernel time, host (Python) time.

    python scripts/device/profile_call.py --device cuda --backends torch,warp,drjit --out DIR

For each backend and case: the median wall time of forward + backward (synchronised), the GPU
time of the kernels it launched (torch.profiler / CUPTI sees every kernel of the process, Warp's
and Dr.Jit's too), the number of kernels, memcpys and synchronisations, and a cProfile of the host
side (top functions by cumulative time). Writes profile.json and profile.txt into --out.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import renderers  # noqa: E402
from vmr_bench import cases as C  # noqa: E402


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def step(case, fv, tex, name):
    rgba = renderers.rasterize(fv, tex, case.settings, renderer=name)
    loss = ((rgba - case.target) ** 2).sum()
    loss.backward()
    fv.grad = None
    tex.grad = None


def profile_one(case, name, repeats: int) -> dict:
    dev = case.face_vertices.device
    fv = case.face_vertices.detach().clone().requires_grad_(True)
    tex = case.textures.detach().clone().requires_grad_(True)
    for _ in range(3):
        step(case, fv, tex, name)
    _sync(dev)
    walls, fwds = [], []
    for _ in range(repeats):
        _sync(dev)
        t0 = time.perf_counter()
        rgba = renderers.rasterize(fv, tex, case.settings, renderer=name)
        loss = ((rgba - case.target) ** 2).sum()
        _sync(dev)
        t1 = time.perf_counter()
        loss.backward()
        fv.grad = None
        tex.grad = None
        _sync(dev)
        t2 = time.perf_counter()
        walls.append(t2 - t0)
        fwds.append(t1 - t0)
    # host side without synchronisation at the end of each step except the last
    pr = cProfile.Profile()
    _sync(dev)
    pr.enable()
    n_prof = 10
    for _ in range(n_prof):
        step(case, fv, tex, name)
    _sync(dev)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("cumulative").print_stats(45)
    s2 = io.StringIO()
    pstats.Stats(pr, stream=s2).sort_stats("tottime").print_stats(30)
    res = {
        "wall_ms": 1e3 * statistics.median(walls),
        "fwd_ms": 1e3 * statistics.median(fwds),
        "cprofile_cumulative": s.getvalue(),
        "cprofile_tottime": s2.getvalue(),
    }
    if dev.type == "cuda":
        from torch.profiler import ProfilerActivity, profile

        n = 10
        with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
            for _ in range(n):
                step(case, fv, tex, name)
            _sync(dev)
        kern_us, n_kern, n_memcpy, memcpy_us = 0.0, 0, 0, 0.0
        names = {}
        api = {}
        for ev in prof.events():
            dt = getattr(ev, "device_type", None)
            is_dev = dt is not None and "CUDA" in str(dt)
            if is_dev:
                us = ev.device_time if hasattr(ev, "device_time") else ev.cuda_time
                lname = ev.name.lower()
                if "memcpy" in lname or "memset" in lname:
                    n_memcpy += 1
                    memcpy_us += us
                else:
                    n_kern += 1
                    kern_us += us
                key = ev.name[:70]
                c, t = names.get(key, (0, 0.0))
                names[key] = (c + 1, t + us)
            else:
                if ev.name.startswith(("cuda", "cu")) and not ev.name.startswith("cudnn"):
                    c, t = api.get(ev.name, (0, 0.0))
                    api[ev.name] = (c + 1, t + ev.cpu_time_total)
        top = sorted(names.items(), key=lambda kv: -kv[1][1])[:25]
        res.update(
            gpu_kernel_ms_per_call=kern_us / n / 1e3,
            gpu_memcpy_ms_per_call=memcpy_us / n / 1e3,
            kernels_per_call=n_kern / n,
            memcpys_per_call=n_memcpy / n,
            top_gpu=[(k, c / n, t / n) for k, (c, t) in top],
            cuda_api=[(k, c / n, t / n) for k, (c, t) in sorted(api.items(), key=lambda kv: -kv[1][1])[:15]],
        )
    return res


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cuda")
    p.add_argument("--backends", default="torch,warp,drjit")
    p.add_argument("--cases", default="sphere1280-b1-64,sphere1280-b8-128,cow-b4-256")
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--out", default="outputs/profile")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    specs = C.select(C.standard_specs(device=a.device), a.cases)
    avail = renderers.available()
    names = [b for b in a.backends.split(",") if avail.get(b) == "available"]
    results = {}
    lines = []
    for spec in specs:
        case = C.build(spec, device=a.device)
        for name in names:
            r = profile_one(case, name, a.repeats)
            results[f"{spec.name}/{name}"] = r
            head = f"== {spec.name} {name}: wall {r['wall_ms']:.2f} ms (fwd {r['fwd_ms']:.2f})"
            if "gpu_kernel_ms_per_call" in r:
                head += (f"; GPU kernels {r['gpu_kernel_ms_per_call']:.3f} ms in {r['kernels_per_call']:.0f} kernels, "
                         f"memcpy/memset {r['gpu_memcpy_ms_per_call']:.3f} ms in {r['memcpys_per_call']:.0f}")
            print(head, flush=True)
            lines.append(head)
            for k, c, t in r.get("top_gpu", [])[:12]:
                lines.append(f"   gpu {t:9.1f} us  x{c:5.1f}  {k}")
            for k, c, t in r.get("cuda_api", []):
                lines.append(f"   api {t:9.1f} us  x{c:5.1f}  {k}")
            lines.append(r["cprofile_cumulative"])
            lines.append(r["cprofile_tottime"])
    (out / "profile.txt").write_text("\n".join(lines))
    (out / "profile.json").write_text(json.dumps(results, indent=1))
    print("\n".join(x for x in lines if x.startswith(("==", "   gpu", "   api"))))


if __name__ == "__main__":
    main()
