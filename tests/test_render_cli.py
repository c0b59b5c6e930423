"""The render command line and image files: PFM round trip, outputs written, bad arguments."""

import json

import numpy as np
import pytest
import torch

from diffusion_course.render.cli import main
from diffusion_course.render.imageio import read_pfm, tonemap, write_pfm


def test_pfm_round_trip_keeps_float32_and_orientation(tmp_path):
    img = torch.rand(5, 7, 3) * 100
    img[0, 0] = torch.tensor([1e6, 1e-6, 0.0])            # row 0 is the top row
    write_pfm(tmp_path / "a.pfm", img)
    back = read_pfm(tmp_path / "a.pfm")
    assert back.dtype == torch.float32 and torch.equal(back, img)
    assert tonemap(img).dtype == np.uint8


def test_cli_writes_images_and_error_curve(tmp_path):
    ref = tmp_path / "ref.pfm"
    scene = "configs/scenes/cornell_box.yaml"
    assert main(["--scene", scene, "--spp", "2", "--resolution", "16", "16", "--out", str(tmp_path),
                 "--seed", "1"]) == 0
    (tmp_path / "cornell_box_path_mis.pfm").rename(ref)
    assert main(["--scene", scene, "--integrator", "light", "--time", "0.5", "--resolution", "16", "16",
                 "--reference", str(ref), "--interval", "0.1", "--out", str(tmp_path), "--threads", "2"]) == 0
    for suffix in (".pfm", ".png", "_error.json", "_error.png"):
        assert (tmp_path / f"cornell_box_light{suffix}").exists()
    data = json.loads((tmp_path / "cornell_box_light_error.json").read_text())
    assert data["curve"] and all(c["rel_mse"] >= 0 for c in data["curve"])
    img = read_pfm(tmp_path / "cornell_box_light.pfm")
    assert img.shape == (16, 16, 3) and torch.isfinite(img).all()


def test_cli_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "0"])
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--time", "1"])
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--integrator", "nope"])
    with pytest.raises(SystemExit):     # a heuristic for an integrator that has none
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--option", "heuristic=power"])
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--integrator", "bdpt",
              "--option", "heuristic=cubic"])
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--integrator", "bdpt",
              "--option", "heuristic"])
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--threads", "0"])
