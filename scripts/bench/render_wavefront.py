"""The wavefront's cost: paths per CPU-second and torch ops per wave, old code against new.

Each variant runs in its own long-lived process (1 thread), so both are
measured in the same run under the same load: the *baseline* imports the
package as it was at a git revision (extracted with ``git archive`` into the
output folder), the others import this checkout, eager or with the dense ray
searches compiled (:meth:`Geometry.compile`, its compile time reported
apart). Rounds alternate between the variants; each round renders ``spp``
passes of ``path_mis`` at 128 x 128 with the same seed. The table gives the
median over rounds of the per-round ratio new / baseline of paths per
CPU-second (neighbouring renders, seconds apart, see the same load), the
load average, whether the image is bitwise the baseline's, and its mean
and relMSE (against the stored reference where there is one, else against
the baseline's image). Ops per wave are counted by a dispatch mode over one
wave of 65,536 paths; for the compiled variant a compiled search counts as
one op.

    python scripts/bench/render_wavefront.py [--rounds 5] [--spp 16] [--base REV] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import io
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENES = ["cornell_box", "pool"]

# -- the worker: one variant, driven by lines of JSON on stdin ----------------------

WORKER = r"""
import collections, hashlib, json, os, sys, time
import torch
from torch.utils._python_dispatch import TorchDispatchMode
torch.set_num_threads(1)
from diffusion_course.render.loader import load_scene
from diffusion_course.render.render import render
from diffusion_course.render.pathtracer import path_trace, path_dimension

compiled = sys.argv[1] == "1"
scenes, compile_s = {}, {}
for name, path in json.loads(sys.argv[2]).items():
    sc = load_scene(path)
    t = time.time()
    if compiled:
        sc.geometry.compile()
    render(sc, "path_mis", spp=4, seed=1, workers=1)    # warm-up (and compilation)
    compile_s[name] = time.time() - t
    scenes[name] = sc


class Count(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.n = 0
    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.n += 1
        return func(*args, **(kwargs or {}))


def ops_per_wave(sc):
    geom = sc.geometry
    u = torch.rand(1 << 16, path_dimension(sc.max_depth, True), generator=torch.Generator().manual_seed(0))
    kernels, inner = getattr(geom, "_kernels", None), [0, 0]
    if compiled:                     # count each compiled search as one op, eagerly
        geom._kernels = None
        for k, name in enumerate(("_dense_nearest", "_dense_blocked")):
            fn = getattr(geom, name)
            def wrapped(*a, fn=fn, k=k):
                before = mode.n
                out = fn(*a)
                inner[k] += mode.n - before - 1
                return out
            setattr(geom, name, wrapped)
    with torch.no_grad(), Count() as mode:
        path_trace(sc, u)
    for name in ("_dense_nearest", "_dense_blocked"):
        geom.__dict__.pop(name, None)
    if compiled:
        geom._kernels = kernels
    return mode.n - sum(inner)


import diffusion_course
print(json.dumps({"package": diffusion_course.__file__, "compile_s": compile_s, "ops": {k: ops_per_wave(s) for k, s in scenes.items()}}), flush=True)
for line in sys.stdin:
    job = json.loads(line)
    res = render(scenes[job["scene"]], "path_mis", spp=job["spp"], seed=job["seed"], workers=1)
    img = res.image.contiguous()
    torch.save(img, job["image"])
    print(json.dumps({"cpu_s": res.cpu_seconds, "paths": res.paths,
                      "sha": hashlib.sha1(img.numpy().tobytes()).hexdigest()}), flush=True)
"""


def _extract(rev: str, dest: Path) -> Path:
    """The package ``diffusion_course`` as of git revision ``rev``, under ``dest``."""
    target = dest / f"base-{rev[:12]}"
    if not (target / "diffusion_course").exists():
        data = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "diffusion_course"],
                              check=True, capture_output=True).stdout
        target.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(data)) as tar:
            tar.extractall(target, filter="data")
    return target


def _worker(pythonpath: Path, compiled: bool, scenes: dict):
    env = dict(os.environ, PYTHONPATH=str(pythonpath), OMP_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-c", WORKER, "1" if compiled else "0", json.dumps(scenes)],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                         cwd=str(pythonpath))     # (``python -c`` puts its folder first on sys.path)
    return p, json.loads(p.stdout.readline())


def _ask(p, job):
    p.stdin.write(json.dumps(job) + "\n")
    p.stdin.flush()
    return json.loads(p.stdout.readline())


def _median(xs):
    xs = sorted(xs)
    m = len(xs) // 2
    return xs[m] if len(xs) % 2 else 0.5 * (xs[m - 1] + xs[m])


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--base", default="main", help="git revision of the baseline")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-wavefront")
    ap.add_argument("--no-compile", action="store_true", help="skip the compiled variant")
    args = ap.parse_args(argv)
    args.out = args.out.resolve()
    import torch
    from diffusion_course.render.imageio import read_pfm
    from diffusion_course.render.film import relative_mse

    args.out.mkdir(parents=True, exist_ok=True)
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", args.base], check=True,
                         capture_output=True, text=True).stdout.strip()
    scenes = {s: str(ROOT / "configs" / "scenes" / f"{s}.yaml") for s in SCENES}
    variants = {"baseline": (_extract(rev, args.out), False), "new": (ROOT, False)}
    if not args.no_compile:
        variants["new, compiled"] = (ROOT, True)
    procs = {k: _worker(path, comp, scenes) for k, (path, comp) in variants.items()}
    rows = {(s, k): [] for s in SCENES for k in variants}
    loads = []
    for _ in range(args.rounds):
        loads.append(os.getloadavg()[0])
        for s in SCENES:
            for k, (p, _) in procs.items():
                img = args.out / f"{s}-{k.replace(', ', '-')}.pt"
                res = _ask(p, {"scene": s, "spp": args.spp, "seed": 7, "image": str(img)})
                rows[(s, k)].append(res | {"image": img})
    loads.append(os.getloadavg()[0])
    for p, _ in procs.values():
        p.stdin.close()
        p.wait()

    lines = [f"Baseline: `{rev[:12]}`; `path_mis`, 128 x 128, {args.spp} spp, 1 thread per "
             f"process, {args.rounds} rounds taken in turns; load average "
             f"{min(loads):.1f}-{max(loads):.1f} on this 2-CPU machine while measuring "
             f"(the benchmark itself counts 1).", "",
             "| scene | variant | torch ops per wave | paths per CPU-second, median | new / baseline "
             "(median of per-round ratios) | range over rounds | compile s | image = baseline | "
             "image mean | relMSE |", "|---|---|---|---|---|---|---|---|---|---|"]
    for s in SCENES:
        ref_path = ROOT / "benchmarks" / f"render_ref_{s}.pfm"
        base_img = torch.load(rows[(s, "baseline")][-1]["image"])
        ref = read_pfm(ref_path) if ref_path.exists() else None
        for k in variants:
            rr = rows[(s, k)]
            rate = [x["paths"] / x["cpu_s"] for x in rr]
            ratio = [a / (b["paths"] / b["cpu_s"]) for a, b in zip(rate, rows[(s, "baseline")])]
            img = torch.load(rr[-1]["image"])
            err = relative_mse(img, ref if ref is not None else base_img)
            lines.append(f"| {s} | {k} | {procs[k][1]['ops'][s]} | {_median(rate):.3g} | "
                         f"{_median(ratio):.3f} | {min(ratio):.2f}-{max(ratio):.2f} | "
                         f"{procs[k][1]['compile_s'][s]:.1f} | "
                         f"{all(x['sha'] == rows[(s, 'baseline')][i]['sha'] for i, x in enumerate(rr))} | "
                         f"{img.double().mean():.5f} | {err:.3g} |")
    note = ("relMSE is against the stored 1024-spp reference (cornell_box) or, without one "
            "(pool), against the baseline's image. Compile s is the first 4-spp render's wall "
            "time including compilation (disk-cached compilations are faster).")
    text = "\n".join(lines + ["", note]) + "\n"
    (args.out / "render_wavefront.md").write_text(text)
    (args.out / "render_wavefront.json").write_text(json.dumps(
        {k[0] + "/" + k[1]: [{kk: (str(vv) if kk == "image" else vv) for kk, vv in x.items()} for x in v]
         for k, v in rows.items()} | {"loads": loads}, indent=1))
    print(text)
    return text


if __name__ == "__main__":
    main()
