"""Every Markov-chain and bidirectional integrator of the registry runs on every stored scene.

``render(scene, name, seconds=...)`` for ``bdpt``, ``pssmlt``, ``mmlt``, ``mlt``, ``mala_pss``
and ``hmc_pss`` on each scene file under ``configs/scenes`` (YAML and Mitsuba XML) at 4 x 4
pixels: no refusal, a finite, non-negative image. The fast test takes small chain counts and
bootstraps (every other setting its default); the slow one the defaults themselves.
"""

import math
import pathlib
import warnings

import pytest
import torch

from diffusion_course.render import render
from diffusion_course.render.camera import PinholeCamera
from diffusion_course.render.film import INTEGRATORS
from diffusion_course.render.loader import load_scene

NAMES = ["bdpt", "pssmlt", "mmlt", "mlt", "mala_pss", "hmc_pss"]
SCENES = sorted(str(p) for p in pathlib.Path("configs/scenes").iterdir() if p.suffix in (".yaml", ".xml"))
SMALL = {"chains": 32, "bootstrap": 512}


def _tiny(path, res=4):
    scene = load_scene(path)
    c = scene.camera
    fov = math.degrees(2 * math.atan(c.tan_x))
    scene.camera = PinholeCamera(c.position.tolist(), (c.position + c.forward).tolist(), c.up.tolist(),
                                 fov, [res, res])
    scene.max_depth = 3
    return scene


def _run(path, name, options):
    with warnings.catch_warnings():          # a short run may warn of stuck chains
        warnings.simplefilter("ignore")
        res = render(_tiny(path), name, seconds=0.01, seed=1, workers=1, batch_paths=256, options=options)
    assert res.image.shape == (4, 4, 3)
    assert torch.isfinite(res.image).all() and (res.image >= 0).all(), (path, name)
    return res


def test_the_registry_holds_them_all():
    assert set(NAMES) <= set(INTEGRATORS) and len(SCENES) >= 6


@pytest.mark.parametrize("path", SCENES)
def test_every_integrator_runs_on_every_stored_scene(path):
    for name in NAMES:
        _run(path, name, None if name == "bdpt" else SMALL)


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENES)
def test_every_integrator_runs_with_its_defaults(path):
    for name in NAMES:
        _run(path, name, None)
