"""The Fréchet distance in the feature space of a small digits classifier.

One sample-quality metric shared by every generative model of the course
(VAE, HVAE, diffusion, EBM, score models) on 8x8 digits. As in FID (Heusel et
al. 2017, Eq. 6), Gaussians are fitted to the features of two image sets and

    d^2 = ||mu_a - mu_b||^2 + Tr(S_a + S_b - 2 (S_a^{1/2} S_b S_a^{1/2})^{1/2}),

the squared 2-Wasserstein distance between the fitted Gaussians. The feature
network is not Inception but an MLP 64 -> 128 -> 32 -> 10 trained once on the
digits train split (``DataConfig`` defaults: seed 0, 20 % test) with seed 0;
its 32 penultimate activations are the features. It is trained on gray and
binarized images alike (half of each batch thresholded at 0.5), so it serves
models of either kind. Its weights and test accuracy are kept in
``diffusion_course/data/digits_classifier.pt``; rebuild them with
``python -m diffusion_course.fid --retrain``.

With a few hundred images in 32 dimensions the covariance estimate is biased,
so the distance between the test and train splits is the metric's floor:
report it beside every model's number (``frechet_floor``).
"""

from __future__ import annotations

import argparse
import functools
import io
from pathlib import Path

import torch
from torch import nn

from diffusion_course.data import load_digits_split

__all__ = [
    "DigitsClassifier",
    "train_classifier",
    "load_classifier",
    "digits_features",
    "frechet_distance",
    "frechet_digits_distance",
    "frechet_floor",
    "WEIGHTS",
]

WEIGHTS = Path(__file__).resolve().parent / "data" / "digits_classifier.pt"
FEATURE_DIM = 32


class DigitsClassifier(nn.Module):
    """MLP classifier of 8x8 digits; ``features`` gives the 32 penultimate activations."""

    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(64, 128), nn.ReLU(), nn.Linear(128, FEATURE_DIM),
                                  nn.ReLU())
        self.head = nn.Linear(FEATURE_DIM, 10)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """``(n, 64)`` in [0, 1] -> ``(n, 32)``."""
        return self.body(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(n, 64)`` -> class logits ``(n, 10)``."""
        return self.head(self.body(x))


def _flat_images(images: torch.Tensor) -> torch.Tensor:
    if images.dim() == 4 and tuple(images.shape[1:]) == (1, 8, 8):
        images = images.reshape(len(images), 64)
    if images.dim() != 2 or images.shape[1] != 64:
        raise ValueError(f"images must have shape (n, 1, 8, 8) or (n, 64), got "
                         f"{tuple(images.shape)}")
    return images.float()


def train_classifier(seed: int = 0, steps: int = 3000) -> tuple[DigitsClassifier, float]:
    """Train the feature network on the digits train split. Returns it and its
    test accuracy (fraction of the 359 test images classified right)."""
    x_tr, y_tr, x_te, y_te = load_digits_split(0, 0.2)
    x_tr, x_te = _flat_images(x_tr), _flat_images(x_te)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = DigitsClassifier()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3, weight_decay=1e-4)
    for _ in range(steps):
        idx = torch.randint(len(x_tr), (128,), generator=gen)
        xb = x_tr[idx]
        flip = torch.rand(len(xb), 1, generator=gen) < 0.5  # half the batch binarized
        xb = torch.where(flip, (xb > 0.5).float(), xb)
        loss = nn.functional.cross_entropy(model(xb), y_tr[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        acc = (model(x_te).argmax(1) == y_te).float().mean().item()
    return model.eval(), acc


@functools.lru_cache(maxsize=1)
def load_classifier() -> tuple[DigitsClassifier, dict]:
    """The committed feature network (eval mode) and its metadata
    (``test_accuracy``, ``seed``, ``steps``)."""
    if not WEIGHTS.is_file():
        raise ValueError(f"classifier weights {WEIGHTS} are missing; rebuild them with "
                         "python -m diffusion_course.fid --retrain")
    blob = torch.load(WEIGHTS, map_location="cpu", weights_only=True)
    model = DigitsClassifier()
    model.load_state_dict(blob["state_dict"])
    return model.eval().requires_grad_(False), dict(blob["meta"])


@torch.no_grad()
def digits_features(images: torch.Tensor) -> torch.Tensor:
    """Classifier features of images in [0, 1]: ``(n, 1, 8, 8)`` or ``(n, 64)`` -> ``(n, 32)``."""
    model, _ = load_classifier()
    return model.features(_flat_images(images).cpu())


def frechet_distance(feat_a: torch.Tensor, feat_b: torch.Tensor) -> float:
    """Squared Fréchet distance between Gaussians fitted to ``(n, d)`` and ``(m, d)``.

    The matrix square roots use symmetric eigendecompositions in float64:
    Tr((S_a^{1/2} S_b S_a^{1/2})^{1/2}) is the sum of the square roots of the
    (clipped non-negative) eigenvalues of a symmetric PSD matrix.
    """
    if feat_a.dim() != 2 or feat_b.dim() != 2 or feat_a.shape[1] != feat_b.shape[1]:
        raise ValueError(f"feat_a and feat_b must be (n, d) and (m, d), got "
                         f"{tuple(feat_a.shape)} and {tuple(feat_b.shape)}")
    if len(feat_a) < 2 or len(feat_b) < 2:
        raise ValueError("feat_a and feat_b need at least 2 rows each")
    a, b = feat_a.double(), feat_b.double()
    mu_a, mu_b = a.mean(0), b.mean(0)
    s_a, s_b = torch.cov(a.T).reshape(a.shape[1], -1), torch.cov(b.T).reshape(b.shape[1], -1)
    lam, vec = torch.linalg.eigh(s_a)
    root_a = (vec * lam.clamp(min=0).sqrt()) @ vec.T
    middle = root_a @ s_b @ root_a
    middle = 0.5 * (middle + middle.T)
    tr_cross = torch.linalg.eigvalsh(middle).clamp(min=0).sqrt().sum()
    d2 = ((mu_a - mu_b) ** 2).sum() + torch.trace(s_a) + torch.trace(s_b) - 2 * tr_cross
    return float(d2.clamp(min=0))


def frechet_digits_distance(samples: torch.Tensor, reference: torch.Tensor) -> float:
    """Fréchet distance between classifier features of two digit sets in [0, 1]."""
    return frechet_distance(digits_features(samples), digits_features(reference))


def frechet_floor(binarize: bool = False, seed: int = 0) -> float:
    """The metric's floor: the distance between the digits test and train splits
    (``DataConfig(seed=seed, binarize=binarize)`` preprocessing)."""
    from diffusion_course.data import DataConfig, load_dataset

    train, test = load_dataset(DataConfig(name="digits", seed=seed, binarize=binarize))
    return frechet_digits_distance(train, test)


def main(argv: list[str] | None = None) -> int:
    """``python -m diffusion_course.fid --retrain``: rebuild the committed weights."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--retrain", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.retrain:
        from diffusion_course.atomic import atomic_write_bytes

        model, acc = train_classifier(args.seed)
        buf = io.BytesIO()
        torch.save({"state_dict": model.state_dict(),
                    "meta": {"test_accuracy": acc, "seed": args.seed, "steps": 3000}}, buf)
        atomic_write_bytes(WEIGHTS, buf.getvalue())
        load_classifier.cache_clear()
        print(f"wrote {WEIGHTS} (test accuracy {acc:.4f})")
    _, meta = load_classifier()
    print(f"classifier test accuracy {meta['test_accuracy']:.4f}; "
          f"floor gray {frechet_floor(False):.3f}, binarized {frechet_floor(True):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
