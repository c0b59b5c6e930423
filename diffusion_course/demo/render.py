"""Demo segment ``render``: a short render of the Cornell box with its error curve.

Path tracing with BSDF sampling only and with next-event estimation + MIS,
a few seconds each, against the stored high-sample reference
(``benchmarks/render_ref_cornell_box.pfm``) when it is there; otherwise
against a longer render made on the spot.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from diffusion_course.render.camera import PinholeCamera
from diffusion_course.render.cli import plot_error_curves
from diffusion_course.render.imageio import atomic_write_bytes, read_pfm, write_pfm, write_png
from diffusion_course.render.loader import load_scene
from diffusion_course.render.render import render

ROOT = Path(__file__).resolve().parents[2]
SECONDS = 5.0
RES = 64          # half the scene's resolution: the reference is averaged 2 x 2 (box filter)


def run(out_dir: Path) -> list[str]:
    """Render, write the images and the error curve into ``out_dir``; one line per file.

    Runs on one thread (restored afterwards): batches of a few thousand paths gain
    little from two, and on a busy machine two threads' barriers can cost tenfold.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(Path(out_dir))
    finally:
        torch.set_num_threads(threads)


def _run(out_dir: Path) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    scene = load_scene(ROOT / "configs/scenes/cornell_box.yaml")
    cam = scene.camera
    scene.camera = PinholeCamera(cam.position.tolist(), (cam.position + cam.forward).tolist(),
                                 cam.up.tolist(), 39.3077, [RES, RES])
    ref_path = ROOT / "benchmarks/render_ref_cornell_box.pfm"
    if ref_path.exists():
        full = read_pfm(ref_path)
        # A box-filtered pixel of the half-resolution image is the mean of its 2 x 2 pixels.
        ref = full.reshape(RES, 2, RES, 2, 3).mean((1, 3))
        ref_note = f"the stored reference {ref_path.name}"
    else:
        ref, ref_note = render(scene, "path_mis", seconds=3 * SECONDS, seed=99).image, "a longer render"
    lines, curves, summary = [], {}, {}
    for name in ("path", "path_mis"):
        res = render(scene, name, seconds=SECONDS, seed=0, reference=ref, interval=SECONDS / 8)
        curves[name] = res.curve
        summary[name] = {"spp": res.spp, "paths_per_second": res.paths_per_second,
                         "rel_mse": res.curve[-1]["rel_mse"]}
        write_pfm(out_dir / f"cornell_box_{name}.pfm", res.image)
        write_png(out_dir / f"cornell_box_{name}.png", res.image)
        lines += [f"{out_dir / f'cornell_box_{name}.png'}: Cornell box, {name}, {res.spp} spp in "
                  f"{res.seconds:.1f} s, relative MSE {res.curve[-1]['rel_mse']:.3g}",
                  f"{out_dir / f'cornell_box_{name}.pfm'}: the same, float32 HDR"]
    plot_error_curves(out_dir / "cornell_box_error.png", curves, f"cornell_box vs {ref_note}")
    atomic_write_bytes(out_dir / "cornell_box_error.json", json.dumps(
        {"reference": ref_note, "runs": summary, "curves": curves}, indent=1).encode())
    lines += [f"{out_dir / 'cornell_box_error.png'}: relative MSE against seconds (log-log), "
              "BSDF sampling vs NEE + MIS",
              f"{out_dir / 'cornell_box_error.json'}: the curves as numbers"]
    return lines
