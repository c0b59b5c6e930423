"""Training data: digits, MNIST / Fashion-MNIST from a local folder, 2-D toy sets.

``load_dataset(cfg) -> (train, test)``: images come as ``(N, 1, H, W)`` float32
in [0, 1] (``pixel_range: unit``) or [-1, 1] (``signed``); 2-D toy sets as
``(N, 2)``. Splits are fixed by ``cfg.seed``: the same config always gives the
same tensors. Nothing is ever downloaded: scikit-learn's digits (1797 8x8
images) ship inside scikit-learn, and MNIST-style data is read from the folder
``data.root`` that the user fills.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch

from diffusion_course.data.toy import TOY_DENSITIES, toy_density

__all__ = ["DataConfig", "load_dataset", "load_digits_split", "IMAGE_SETS"]

IMAGE_SETS = ("digits", "mnist", "fashion_mnist")

# torchvision class name, folder below data.root, files it needs (unzipped).
_TORCHVISION = {
    "mnist": ("MNIST", "MNIST/raw"),
    "fashion_mnist": ("FashionMNIST", "FashionMNIST/raw"),
}
_IDX_FILES = ("train-images-idx3-ubyte", "train-labels-idx1-ubyte",
              "t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte")


@dataclass
class DataConfig:
    """Which data set, where it lives, how it is split and scaled.

    ``num_train`` / ``num_test``: 0 keeps the data set's own sizes (for toy
    sets: 10000 / 2000 draws); a positive value takes the first rows of the
    fixed split. ``test_fraction`` splits digits (which has no official test
    set). ``binarize`` thresholds image intensities at 0.5 to {0, 1} (for a
    Bernoulli likelihood). ``root`` is the folder holding MNIST-style data.
    """

    name: Literal["digits", "eight_gaussians", "two_moons", "swiss_roll", "checkerboard",
                  "pinwheel", "mnist", "fashion_mnist"] = "digits"
    root: str | None = None
    seed: int = 0
    num_train: int = 0
    num_test: int = 0
    test_fraction: float = 0.2
    binarize: bool = False
    pixel_range: Literal["unit", "signed"] = "unit"

    def __post_init__(self) -> None:
        if self.num_train < 0 or self.num_test < 0:
            bad = "num_train" if self.num_train < 0 else "num_test"
            raise ValueError(f"{bad} must be >= 0, got {getattr(self, bad)}")
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {self.test_fraction}")
        if self.name in _TORCHVISION and not self.root:
            raise ValueError(f"root: {self.name} needs data.root, the folder holding "
                             f"{_TORCHVISION[self.name][1]}/ (nothing is downloaded)")
        if self.name not in IMAGE_SETS and (self.binarize or self.pixel_range != "unit"):
            raise ValueError(f"binarize/pixel_range apply to images only, not {self.name}")


# ----------------------------------------------------------------------------
# Loaders
# ----------------------------------------------------------------------------
def load_digits_split(seed: int = 0, test_fraction: float = 0.2):
    """scikit-learn's digits, split by a permutation seeded with ``seed``.

    Returns ``(x_train, y_train, x_test, y_test)``: images ``(N, 1, 8, 8)``
    float32 in [0, 1] (raw 0..16 intensities / 16), labels ``(N,)`` int64.
    """
    from sklearn.datasets import load_digits  # bundled csv, no download

    raw = load_digits()
    x = torch.tensor(raw.images, dtype=torch.float32).unsqueeze(1) / 16.0
    y = torch.tensor(raw.target, dtype=torch.int64)
    perm = torch.randperm(len(x), generator=torch.Generator().manual_seed(seed))
    n_test = int(round(test_fraction * len(x)))
    test, train = perm[:n_test], perm[n_test:]
    return x[train], y[train], x[test], y[test]


def _load_torchvision(cfg: DataConfig) -> tuple[torch.Tensor, torch.Tensor]:
    cls_name, sub = _TORCHVISION[cfg.name]
    folder = Path(cfg.root).expanduser() / sub
    missing = [f for f in _IDX_FILES if not (folder / f).is_file()]
    if missing:
        raise ValueError(
            f"data.root: {cfg.name} not found. Put the four unzipped files "
            f"{', '.join(_IDX_FILES)} into {folder}/ (missing: {', '.join(missing)}); "
            f"nothing is downloaded at run time.")
    import torchvision  # imported only when MNIST-style data is asked for

    cls = getattr(torchvision.datasets, cls_name)
    out = []
    for train in (True, False):
        ds = cls(str(Path(cfg.root).expanduser()), train=train, download=False)
        out.append(ds.data.to(torch.float32).unsqueeze(1) / 255.0)
    return out[0], out[1]


def _load_toy(cfg: DataConfig) -> tuple[torch.Tensor, torch.Tensor]:
    density = toy_density(cfg.name)
    n_train = cfg.num_train or 10000
    n_test = cfg.num_test or 2000
    # Separate seeded streams, so that changing num_train never changes the test set.
    g_train = torch.Generator().manual_seed(2 * cfg.seed)
    g_test = torch.Generator().manual_seed(2 * cfg.seed + 1)
    return density.sample(n_train, g_train), density.sample(n_test, g_test)


def load_dataset(cfg: DataConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The fixed train and test splits for ``cfg``, as float32 CPU tensors.

    Images: ``(N, 1, H, W)``; toy sets: ``(N, 2)``. Raises ``ValueError``
    naming ``data.root`` when MNIST-style files are missing.
    """
    if not isinstance(cfg, DataConfig):
        raise ValueError(f"cfg must be a DataConfig, got {type(cfg).__name__}")
    if cfg.name in TOY_DENSITIES:
        return _load_toy(cfg)
    if cfg.name == "digits":
        train, _, test, _ = load_digits_split(cfg.seed, cfg.test_fraction)
    else:
        train, test = _load_torchvision(cfg)
    if cfg.num_train:
        train = train[: cfg.num_train]
    if cfg.num_test:
        test = test[: cfg.num_test]
    if cfg.binarize:
        train, test = (train > 0.5).float(), (test > 0.5).float()
    if cfg.pixel_range == "signed":
        train, test = 2.0 * train - 1.0, 2.0 * test - 1.0
    return train.contiguous(), test.contiguous()
