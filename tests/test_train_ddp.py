"""Two-process data-parallel training (torchrun, gloo) equals one process on the same
global batch.

The model here has a deterministic loss (a linear autoencoder's squared error, on two moons),
so the only difference between the runs is the order of floating-point sums:
the mean over 32 rows in one process versus the average of two means over 16
rows after DDP's all-reduce. Weights must then agree to float32 round-off.
"""

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
import yaml
from torch import nn

from diffusion_course.train import build_config, load_checkpoint, train

ROOT = Path(__file__).resolve().parent.parent
# the config names this module as "test_train_ddp:LinearAutoencoder"; make it importable
# under any pytest import mode (the torchrun workers get it through PYTHONPATH)
if str(ROOT / "tests") not in sys.path:
    sys.path.insert(0, str(ROOT / "tests"))

TORCHRUN = (shutil.which("torchrun", path=str(Path(sys.executable).parent))
            or shutil.which("torchrun"))
needs_torchrun = pytest.mark.skipif(TORCHRUN is None, reason="torchrun not installed")


def _train_on_two_processes(cfg_path, pythonpath):
    """``scripts/train.py --config cfg_path`` under torchrun with 2 processes; it must succeed."""
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(str(p) for p in pythonpath)}
    proc = subprocess.run(
        [TORCHRUN, "--standalone", "--nnodes=1", "--nproc_per_node=2",
         str(ROOT / "scripts" / "train.py"), "--config", str(cfg_path)],
        env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]


@dataclass
class LinearAutoencoderConfig:
    code: int = 4


class LinearAutoencoder(nn.Module):
    """x -> W2 W1 x with squared error: a model whose loss draws no random numbers."""

    Config = LinearAutoencoderConfig

    def __init__(self, cfg, data_shape):
        super().__init__()
        self.shape = tuple(data_shape)
        d = int(torch.tensor(self.shape).prod())
        self.enc, self.dec = nn.Linear(d, cfg.code), nn.Linear(cfg.code, d)

    @classmethod
    def from_config(cls, cfg, data_shape):
        return cls(cfg, data_shape)

    def loss(self, batch):
        x = batch.flatten(1)
        return ((self.dec(self.enc(x)) - x) ** 2).sum(1).mean()

    def evaluate(self, batch):
        return {"mse": float(self.loss(batch))}

    def sample(self, n, generator=None):
        z = torch.randn(n, self.enc.out_features, generator=generator)
        return self.dec(z).reshape(n, *self.shape)


def _config(out_dir):
    return {"model": {"name": "test_train_ddp:LinearAutoencoder", "code": 1},
            "data": {"name": "two_moons", "num_train": 512, "num_test": 64},
            "train": {"steps": 12, "batch_size": 32, "lr": 1e-2, "eval_every": 6,
                      "checkpoint_every": 12, "eval_size": 64, "progress": False},
            "out_dir": str(out_dir)}


@needs_torchrun
def test_two_processes_match_one(tmp_path):
    single = train(build_config(_config(tmp_path / "single")))
    cfg_path = tmp_path / "ddp.yaml"
    cfg_path.write_text(yaml.safe_dump(_config(tmp_path / "ddp")))
    _train_on_two_processes(cfg_path, [ROOT / "tests", ROOT])
    ddp = load_checkpoint(tmp_path / "ddp" / "checkpoint.pt")
    assert ddp["step"] == 12
    for key, value in single.model.state_dict().items():
        # float32 round-off of differently ordered sums, amplified over 12 Adam steps
        torch.testing.assert_close(ddp["model"][key], value, rtol=1e-4, atol=1e-5)
    # and it trained: the held-out error fell
    recs = ddp["records"]
    assert recs[-1]["mse"] < 0.95 * recs[0]["mse"]  # a deterministic metric: no noise


def _ebm_config(out_dir):
    return {"model": {"name": "ebm", "net": "mlp", "hidden": [16], "sampler": "ula",
                      "step_size": 0.02, "mcmc_steps": 2, "init": "buffer", "buffer_size": 64,
                      "reinit_prob": 0.0, "sample_steps": 5, "grid_resolution": 16,
                      "grid_reference": "eight_gaussians"},
            "data": {"name": "eight_gaussians", "num_train": 256, "num_test": 64},
            "train": {"steps": 3, "batch_size": 16, "lr": 1e-3, "eval_every": 3,
                      "checkpoint_every": 3, "eval_size": 64, "progress": False},
            "out_dir": str(out_dir)}


@needs_torchrun
def test_rank_1_replay_buffer_writes_survive(tmp_path):
    """DDP broadcasts rank 0's module buffers at every forward; the EBM shares its replay
    writes on purpose, so the checkpoint's buffer holds the rows rank 1 drew as well."""
    from diffusion_course.models.registry import build_model
    from diffusion_course.train.loop import _mix

    raw = _ebm_config(tmp_path / "ddp")
    cfg_path = tmp_path / "ebm.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    _train_on_two_processes(cfg_path, [ROOT])
    replay = load_checkpoint(tmp_path / "ddp" / "checkpoint.pt")["model"]["replay"]

    # the rows each rank drew: the loop seeds the global generator with (seed, 4, step,
    # rank) before each step, and the EBM's first draw in loss() is the buffer rows
    cfg = build_config(raw)
    seed, m = cfg.train.seed, cfg.train.batch_size // 2
    drawn = {r: set() for r in (0, 1)}
    for step in range(cfg.train.steps):
        for r in (0, 1):
            torch.manual_seed(_mix(seed, 4, step, r))
            drawn[r] |= set(torch.randint(cfg.model.buffer_size, (m,)).tolist())
    torch.manual_seed(_mix(seed, 0))  # the initial buffer, as the loop builds it
    initial = build_model(cfg.model_name, cfg.model, (2,)).replay
    moved = {i for i in range(cfg.model.buffer_size) if not torch.equal(replay[i], initial[i])}
    only_rank_1 = drawn[1] - drawn[0]
    assert only_rank_1, "the seeds should give rank 1 rows of its own"
    assert only_rank_1 <= moved  # rank 1's chains survived (they were lost to rank 0's buffer)
    assert moved == drawn[0] | drawn[1]  # and nothing else changed
