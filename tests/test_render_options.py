"""Integrator settings (``render/options.py``): one scene-file section, one flag, named errors.

Each integrator with settings reads them from ``render.options.<integrator>`` in the scene
file, from ``render(..., options=)`` and from ``--option KEY=VALUE``, later over earlier; an
unknown key names where it was found and the nearest known key. The settings reach the
integrator: BDPT's heuristic and MMLT's change the image exactly as the explicit argument does.
"""

from __future__ import annotations

import copy

import pytest
import torch
import yaml

from diffusion_course.render import render
from diffusion_course.render.film import INTEGRATORS, bdpt_integrator, get_integrator
from diffusion_course.render.loader import scene_from_dict
from diffusion_course.render.mmlt import MMLTOptions, MMLTTarget
from diffusion_course.render.options import resolve_options
from diffusion_course.render.pss_kernels import MCMCOptions

with open("configs/scenes/cornell_box.yaml") as fh:
    CORNELL = yaml.safe_load(fh)


def cornell(options=None, res=6):
    d = copy.deepcopy(CORNELL)
    d["camera"]["resolution"] = [res, res]
    d["render"]["max_depth"] = 3
    if options is not None:
        d["render"]["options"] = options
    return scene_from_dict(d, name="cornell_box")


def test_every_integrator_with_settings_names_its_class():
    takes = {n for n, integ in INTEGRATORS.items() if integ.options is not None}
    assert takes == {"bdpt", "pssmlt", "mala_pss", "hmc_pss", "mmlt", "mlt"}
    for name in takes:                    # the defaults of every class are valid settings
        assert isinstance(resolve_options(get_integrator(name)), INTEGRATORS[name].options)


def test_bdpt_heuristic_from_the_scene_file_is_the_explicit_one():
    # Same seed, same paths: the image differs from the power heuristic's only through the
    # MIS weights, and equals the explicitly built balance integrator's bit for bit.
    scene = cornell({"bdpt": {"heuristic": "balance"}})
    a = render(scene, "bdpt", spp=2, seed=3, workers=1).image
    b = render(cornell(), bdpt_integrator("balance"), spp=2, seed=3, workers=1).image
    c = render(cornell(), "bdpt", spp=2, seed=3, workers=1).image
    d = render(cornell(), "bdpt", spp=2, seed=3, workers=1, options={"heuristic": "balance"}).image
    assert torch.equal(a, b) and torch.equal(a, d) and not torch.equal(a, c)


def test_mmlt_settings_and_heuristic_reach_its_target():
    scene = cornell({"mmlt": {"heuristic": "balance", "chains": 16}})
    integ = get_integrator("mmlt")
    opts = resolve_options(integ, None, scene)
    assert opts == MMLTOptions(heuristic="balance", chains=16)
    bound = integ.bind(opts)
    target = bound.target(scene, features=None)
    assert isinstance(target, MMLTTarget) and target.heuristic == "balance"
    # An MCMCOptions object (the primary-sample-space settings) is extended with the defaults.
    assert resolve_options(integ, MCMCOptions(chains=8)) == MMLTOptions(chains=8)
    with pytest.raises(ValueError, match=r"render\.options\.mmlt\.heuristic: expected one of"):
        cornell({"mmlt": {"heuristic": "cubic"}})
    with pytest.raises(ValueError, match="num_leapfrog: a setting of hmc_pss, not of mmlt"):
        cornell({"mmlt": {"num_leapfrog": 2}})


def test_named_errors_with_the_nearest_key():
    cases = [({"pssmtl": {}}, r"render\.options\.pssmtl: unknown integrator \(did you mean 'pssmlt'\?\)"),
             ({"path": {}}, r"render\.options\.path: the integrator path takes no settings"),
             ({"mlt": {"p_len": 0.2}}, r"render\.options\.mlt\.p_len: unknown setting \(did you mean 'p_lens'\?\)"),
             ({"bdpt": {"heuristic": "balanse"}}, r"did you mean 'balance'"),
             ({"bdpt": 3}, r"render\.options\.bdpt: expected a mapping"),
             ([1], r"render\.options: expected a mapping")]
    for options, message in cases:
        with pytest.raises(ValueError, match=message):
            cornell(options)
    with pytest.raises(ValueError, match="render: unknown key.*did you mean 'options'"):
        scene_from_dict({**copy.deepcopy(CORNELL), "render": {"option": {}}})
    with pytest.raises(ValueError, match="path_mis takes no settings"):
        render(cornell(), "path_mis", spp=1, options={"chains": 4})
    # A settings object is for the integrators of its class; the others ignore it.
    assert resolve_options(get_integrator("path_mis"), MCMCOptions(chains=4)) is None
    with pytest.raises(ValueError, match="expected MLTOptions or a mapping"):
        render(cornell(), "mlt", spp=1, options=MCMCOptions())


def test_cli_option_flag_and_its_other_spellings(tmp_path, capsys):
    from diffusion_course.render.cli import main
    base = ["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--resolution", "4", "4",
            "--max-depth", "2", "--out", str(tmp_path)]
    assert main(base + ["--integrator", "mmlt", "--option", "heuristic=balance", "chains=16",
                        "--mcmc", "bootstrap=256"]) == 0
    assert main(base + ["--integrator", "mlt", "--mlt", "chains=8", "bootstrap=256"]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(base + ["--integrator", "mmlt", "--option", "step_size=0.1"])
    assert "step_size: a setting of mala_pss and hmc_pss, not of mmlt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(base + ["--integrator", "bdpt", "--option", "heuristik=power"])
    assert "did you mean 'heuristic'?" in capsys.readouterr().err
