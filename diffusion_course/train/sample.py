"""``dcourse sample`` / ``scripts/sample.py``: draw samples from a trained checkpoint.

    python scripts/sample.py --checkpoint runs/vae_digits/checkpoint.pt --num 64 --out s.png

``--out`` ending in ``.png`` writes an image grid (image data) or a scatter plot
(2-D data); ending in ``.pt`` writes the raw tensor ``(num, *data_shape)``.
Diffusion models take ``--sampler`` (ddpm, ddim, heun, dpmpp_2m, dpmpp_3m, unipc) and ``--nfe``
(network evaluations) in place of their config's choice.
"""

from __future__ import annotations

import inspect
import io
import math
import sys
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure
from diffusion_course.errors import did_you_mean
from diffusion_course.train.checkpoint import atomic_write_bytes, load_checkpoint

__all__ = ["main", "load_trained", "image_grid", "save_png"]


def load_trained(path: str | Path, device: str | torch.device = "cpu", use_ema: bool = True):
    """Rebuild the model of a checkpoint. Returns ``(model, resolved_config_dict)``.

    The EMA weights are loaded when the run kept them and ``use_ema`` is true.
    """
    from diffusion_course.models.registry import build_model
    from diffusion_course.train.config import build_config

    ckpt = load_checkpoint(path, map_location=device, training=True, model_only=True)
    cfg = build_config(ckpt["config"])
    model = build_model(cfg.model_name, cfg.model, tuple(ckpt["data_shape"]))
    weights = ckpt["ema"] if use_ema and ckpt.get("ema") is not None else ckpt["model"]
    model.load_state_dict(weights)
    return model.to(device).eval(), ckpt["config"]


def image_grid(images: torch.Tensor, nrow: int | None = None, pad: int = 1) -> torch.Tensor:
    """Tile ``(n, C, H, W)`` images in [0, 1] into one ``(C, H', W')`` grid."""
    if images.dim() != 4:
        raise ValueError(f"images must have shape (n, C, H, W), got {tuple(images.shape)}")
    n, c, h, w = images.shape
    nrow = nrow or math.ceil(math.sqrt(n))
    rows = math.ceil(n / nrow)
    grid = torch.ones(c, rows * (h + pad) + pad, nrow * (w + pad) + pad)
    for i in range(n):  # a handful of tiles for a figure, not a hot loop
        r, q = divmod(i, nrow)
        grid[:, pad + r * (h + pad): pad + r * (h + pad) + h,
             pad + q * (w + pad): pad + q * (w + pad) + w] = images[i].clamp(0, 1)
    return grid


def save_png(samples: torch.Tensor, path: str | Path, title: str = "",
             nrow: int | None = None) -> None:
    """Write image samples ``(n, C, H, W)`` in [0, 1] as a grid (``nrow`` per
    row, default square), or 2-D points ``(n, 2)`` as a scatter plot, to
    ``path`` (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = samples.detach().float().cpu()
    if samples.dim() == 4:
        grid = image_grid(samples, nrow)
        h, w = grid.shape[1:]
        inch = min(0.08, 8.0 / max(h, w))  # inches per pixel: at most 8 inches across
        fig, ax = plt.subplots(figsize=(w * inch + 0.4, h * inch + 0.6))
        img = grid[0] if grid.shape[0] == 1 else grid.permute(1, 2, 0)
        ax.imshow(img.numpy(), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.axis("off")
    elif samples.dim() == 2 and samples.shape[1] == 2:
        fig, ax = plt.subplots(figsize=(4, 4))
        ax.scatter(samples[:, 0], samples[:, 1], s=2, alpha=0.5)
        ax.set_aspect("equal")
    else:
        raise ValueError(f"samples must be images (n, C, H, W) or points (n, 2), "
                         f"got {tuple(samples.shape)}")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=100)


def _sample_kwargs(model, sampler: str | None, nfe: int | None) -> dict:
    """``--sampler``/``--nfe`` as keyword arguments of ``model.sample``, checked against it."""
    if sampler is None and nfe is None:
        return {}
    accepted = inspect.signature(model.sample).parameters
    name = type(model).__name__
    if "sampler" not in accepted or "nfe" not in accepted:
        raise ValueError(f"--sampler/--nfe: {name} has no choice of sampler or number of "
                         "steps (diffusion models only)")
    kwargs: dict = {}
    if sampler is not None:
        from diffusion_course.models.diffusion import SAMPLERS

        if sampler not in SAMPLERS:
            raise ValueError(f"--sampler {sampler!r}: unknown diffusion sampler"
                             f"{did_you_mean(sampler, SAMPLERS)} (known: {', '.join(SAMPLERS)})")
        kwargs["sampler"] = sampler
    if nfe is not None:
        if nfe < 1:
            raise ValueError(f"--nfe must be >= 1, got {nfe}")
        kwargs["nfe"] = nfe
    return kwargs


def _sample(argv: list[str]) -> int:
    from diffusion_course.cli import command_parser

    parser = command_parser("dcourse sample", __doc__)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint")
    from diffusion_course import pretrained

    source.add_argument("--pretrained", metavar="NAME", help="a model shipped in the package "
                        f"(diffusion_course.pretrained): {', '.join(pretrained.names())}, or "
                        "the part before '_' (vdm for vdm_digits)")
    parser.add_argument("--num", type=int, default=64)
    parser.add_argument("--out", required=True, help="FILE.png (grid/scatter) or FILE.pt")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sampler", default=None,
                        help="diffusion models: ddpm, ddim, heun, dpmpp_2m, dpmpp_3m or unipc (default: the config's)")
    parser.add_argument("--nfe", type=int, default=None,
                        help="diffusion models: number of network evaluations (default: the config's)")
    args = parser.parse_args(argv)
    if args.num < 1:
        raise ValueError(f"--num must be >= 1, got {args.num}")
    out = Path(args.out)
    if out.suffix not in (".png", ".pt"):
        raise ValueError(f"--out must end in .png or .pt, got {args.out!r}")
    if args.pretrained:
        args.checkpoint = pretrained.path(args.pretrained)
    model, cfg = load_trained(args.checkpoint, args.device)
    kwargs = _sample_kwargs(model, args.sampler, args.nfe)
    gen = torch.Generator(device=args.device).manual_seed(args.seed)
    with torch.no_grad():
        samples = model.sample(args.num, generator=gen, **kwargs)
    if out.suffix == ".pt":
        buf = io.BytesIO()
        torch.save(samples.cpu(), buf)
        atomic_write_bytes(out, buf.getvalue())
    else:
        if cfg["data"].get("pixel_range") == "signed":
            samples = (samples + 1.0) / 2.0
        save_png(samples, out, title=f"{cfg['model']['name']} samples")
    print(f"wrote {args.num} samples to {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Load ``--checkpoint``, draw ``--num`` samples with ``--seed``, write ``--out``; the exit code."""
    from diffusion_course.cli import run_command

    return run_command("dcourse sample", _sample, sys.argv[1:] if argv is None else argv)
