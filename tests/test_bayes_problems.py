"""The worked problems' pieces: the double well's exact masses and escape, the digits BNN's
loss and ensemble, config validation and the ``scripts/sgld.py`` entry point."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from diffusion_course.bayes import bnn, wells
from diffusion_course.bayes.bnn import BNNConfig, load_data
from diffusion_course.bayes.config import from_dict, load_yaml, parse_overrides
from diffusion_course.bayes.linreg import LinRegConfig
from diffusion_course.bayes.mixture import MixtureConfig
from diffusion_course.bayes.predictive import classification_metrics, predictive_log_probs
from diffusion_course.optim import SGLD

ROOT = Path(__file__).resolve().parent.parent


def test_double_well_exact_mass_and_barrier():
    assert wells.deep_basin_mass(2.0, 0.0) == pytest.approx(0.5, abs=1e-9)  # symmetric
    assert wells.barrier(2.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    # Tilted: U'(barrier) = 0 and the deep well (left) holds more than half the mass.
    top = wells.barrier(2.0, 0.5)
    assert 4 * 2.0 * top * (top * top - 1) + 0.5 == pytest.approx(0.0, abs=1e-9)
    assert wells.deep_basin_mass(2.0, 0.5) > 0.6
    with pytest.raises(ValueError, match="b must"):
        wells.WellsConfig(b=5.0)


def test_sgd_stays_in_its_basin_and_sgld_reaches_the_boltzmann_mass():
    """Same noisy gradients for both; after 2500 steps (the occupancy relaxes in ~500) the
    SGLD chains' deep-well fraction is within 4 standard errors, sqrt(m (1 - m) / C), of
    the exact mass of exp(-U)."""
    cfg = wells.WellsConfig(chains=400, num_steps=2500, seed=1)
    exact = wells.deep_basin_mass(cfg.a, cfg.b)
    top = wells.barrier(cfg.a, cfg.b)
    sgd = wells.run_chains(cfg, temperature=0.0).samples[0]
    assert (sgd > top).all()  # every chain, every step
    sgld = wells.run_chains(cfg, temperature=1.0).samples[0]
    frac = (sgld[-1] < top).double().mean()
    assert abs(frac - exact) < 4 * math.sqrt(exact * (1 - exact) / cfg.chains)


def test_bnn_loss_on_the_full_data_is_the_negative_log_posterior():
    x, y, _, _ = load_data()
    x, y = x[:50], y[:50]
    model = bnn.make_model(8, seed=0)
    loss = bnn.loss_fn(model, x, y, batch_size=50, prior_std=2.0,
                       generator=torch.Generator().manual_seed(0))()
    nll = torch.nn.functional.cross_entropy(model(x), y, reduction="sum")
    prior = sum((p * p).sum() for p in model.parameters()) / (2 * 4.0)
    torch.testing.assert_close(loss, nll + prior)


def test_a_short_sgld_run_gives_an_ensemble_at_least_as_good_as_its_members():
    """Jensen: -log mean_s p_s <= mean_s -log p_s, exactly, on every test point; and the
    network learns (chance accuracy is 0.1)."""
    cfg = BNNConfig(num_steps=150, burn_in=100, thin=10)
    data = load_data()
    trace, per_sample = bnn._run(cfg, SGLD, dict(lr=1e-4,
                                                 generator=torch.Generator().manual_seed(0)), data)
    assert per_sample.shape == (5, len(data[3]), 10)
    ens = classification_metrics(predictive_log_probs(per_sample), data[3])
    members = [classification_metrics(lp, data[3])["nll"] for lp in per_sample]
    assert ens["nll"] <= sum(members) / len(members) + 1e-6
    assert ens["accuracy"] > 0.5


def test_configs_reject_unknown_keys_wrong_types_and_ranges():
    with pytest.raises(ValueError, match="chians"):
        from_dict(MixtureConfig, {"chians": 3})
    with pytest.raises(ValueError, match="chains"):
        from_dict(MixtureConfig, {"chains": "many"})
    with pytest.raises(ValueError, match="chains"):
        from_dict(MixtureConfig, {"chains": 0})
    with pytest.raises(ValueError, match="lrs"):
        from_dict(LinRegConfig, {"lrs": [0.1, -1.0]})
    with pytest.raises(ValueError, match="burn_in"):
        from_dict(BNNConfig, {"burn_in": 5000, "num_steps": 100})
    assert from_dict(MixtureConfig, {"lr_start": 1}).lr_start == 1.0
    assert parse_overrides(["chains=7", "box=[0, 1, 0, 1]"]) == {"chains": 7, "box": [0, 1, 0, 1]}
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["chains"])


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("sgld_*.yaml")))
def test_every_shipped_config_is_valid(path):
    values = load_yaml(path)
    cls = {"mixture": MixtureConfig, "linreg": LinRegConfig, "bnn": BNNConfig,
           "wells": wells.WellsConfig}[values["problem"]]
    from_dict(cls, values)


def test_script_runs_a_problem_from_its_config(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts" / "sgld.py"), "--config",
           str(ROOT / "configs" / "sgld_wells.yaml"), "--out", str(tmp_path), "--no-progress",
           "--set", "chains=20", "num_steps=200"]
    subprocess.run(cmd, check=True, capture_output=True, env={"OMP_NUM_THREADS": "1",
                                                              "PATH": "/usr/bin:/bin"})
    result = json.loads((tmp_path / "wells" / "wells.json").read_text())
    assert result["runs"]["SGD"]["final_deep_fraction"] == 0.0
    assert (tmp_path / "wells" / "wells.png").stat().st_size > 1000
