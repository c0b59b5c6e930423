"""VAE benchmark: VAE and hierarchical VAE on digits, bounds and sample quality
against training wall time.

Both models are trained by the shared training loop from their configs
(``configs/vae_digits.yaml``, ``configs/hvae_digits.yaml``); every evaluation
records the test ELBO and IWAE-100 (nats per image, Bernoulli likelihood on
digits binarized at 0.5) and the Fréchet digits distance of 1000 samples
(decoder means) to the binarized test split. The metric's floor, the distance
from 1000 train images to the same test split, is reported beside it.

Headline: each trained model is sampled with ``SAMPLE_SEEDS`` generators
(1000 samples each) and its final FD reported as the median over them with
the range; the test ELBO likewise over as many evaluation seeds (the
encoder's draws). One training run per model (``TRAIN_SEEDS``): five
training seeds of both models cost about five times this section's time,
more than a shared two-core machine gives it, so the spread covers sampling
and evaluation, not training.
Writes ``vae.json``, ``vae_curves.png``, ``vae_samples.png`` and
``vae_recon.png`` into ``out_dir`` and returns the Markdown section.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import sys

import torch

from diffusion_course.data import DataConfig, load_dataset
from diffusion_course.fid import frechet_digits_distance, load_classifier
from diffusion_course.train import load_config, train
from diffusion_course.atomic import atomic_write_text
from diffusion_course.train.sample import image_grid

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _headline import fmt_spread, over_seeds  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RUNS = {"VAE": "configs/vae_digits.yaml", "HVAE": "configs/hvae_digits.yaml"}
SAMPLE_SEEDS = 5  # headline statistics need at least five
TRAIN_SEEDS = 1  # see the module docstring


def _train_all(quick: bool) -> dict:
    out = {}
    for label, path in RUNS.items():
        sets = [f"out_dir={ROOT / 'runs' / 'bench_vae' / label.lower()}", "train.progress=true"]
        if quick:
            sets += ["train.steps=200", "train.eval_every=100", "train.fid_samples=200"]
        cfg = load_config(ROOT / path, sets)
        result = train(cfg)
        out[label] = {"config": str(path), "records": result.records, "model": result.model,
                      "cfg": cfg}
    return out


def _headline(runs: dict, n_fd: int) -> dict:
    """FD and test ELBO of each final model over ``SAMPLE_SEEDS`` sampling / evaluation seeds."""
    from diffusion_course.train.loop import evaluate_model

    _, test_x = load_dataset(DataConfig(name="digits", binarize=True))
    models = {}
    for label, run in runs.items():
        model = run["model"].eval()
        fds, elbos = [], []
        for seed in range(SAMPLE_SEEDS):
            with torch.no_grad():
                x = model.sample(n_fd, torch.Generator().manual_seed(100 + seed))
            fds.append(frechet_digits_distance(x, test_x))
            elbos.append(evaluate_model(model, test_x, run["cfg"].train.eval_batch_size,
                                        1000 + seed)["elbo"])
            print(f"  vae {label} sampling seed {seed}: FD {fds[-1]:.2f}, ELBO {elbos[-1]:.2f}",
                  flush=True)
        models[label] = {"fd": over_seeds(fds), "elbo": over_seeds(elbos)}
    return {"what": (f"median [min, max] over {SAMPLE_SEEDS} sampling seeds of {n_fd} samples "
                     f"(FD) and {SAMPLE_SEEDS} evaluation seeds (ELBO) of one trained model each"),
            "sample_seeds": SAMPLE_SEEDS, "train_seeds": TRAIN_SEEDS, "models": models}


def _floor(n: int) -> float:
    train_x, test_x = load_dataset(DataConfig(name="digits", binarize=True))
    return frechet_digits_distance(train_x[:n], test_x)


def _figures(runs: dict, floor: float, out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for color, (label, run) in zip(("C0", "C3"), runs.items()):
        recs = [r for r in run["records"] if r["step"] > 0]
        t = [r["wall_time"] for r in recs]
        axes[0].plot(t, [r["elbo"] for r in recs], marker="o", ms=3, color=color,
                     label=f"{label} ELBO")
        axes[0].plot(t, [r["iwae100"] for r in recs], ls="--", color=color,
                     label=f"{label} IWAE-100")
        axes[1].plot(t, [r["fd"] for r in recs], marker="o", ms=3, color=color, label=label)
    axes[1].axhline(floor, color="k", ls=":", label="floor (train vs test)")
    axes[0].set_ylabel("test bound (nats / image)")
    axes[1].set_ylabel("Fréchet digits distance")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("training wall time (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "vae_curves.png", dpi=100)
    plt.close(fig)

    _, test_x = load_dataset(DataConfig(name="digits", binarize=True))
    gen = torch.Generator().manual_seed(0)
    fig, axes = plt.subplots(1, len(runs), figsize=(4 * len(runs), 4))
    for ax, (label, run) in zip(axes, runs.items()):
        ax.imshow(image_grid(run["model"].sample(64, gen))[0], cmap="gray", vmin=0, vmax=1)
        ax.set_title(f"{label} samples (decoder means)")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out_dir / "vae_samples.png", dpi=100)
    plt.close(fig)

    x = test_x[:16]
    fig, axes = plt.subplots(1 + len(runs), 1, figsize=(8, 1.3 * (1 + len(runs))))
    axes[0].imshow(image_grid(x, nrow=16)[0], cmap="gray", vmin=0, vmax=1)
    axes[0].set_title("test images", fontsize=9)
    for ax, (label, run) in zip(axes[1:], runs.items()):
        ax.imshow(image_grid(run["model"].reconstruct(x), nrow=16)[0], cmap="gray", vmin=0,
                  vmax=1)
        ax.set_title(f"{label} reconstructions", fontsize=9)
    for ax in axes:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out_dir / "vae_recon.png", dpi=100)
    plt.close(fig)


def run(out_dir: Path, quick: bool = False) -> str:
    """Train both models, write JSON and figures into ``out_dir``, return Markdown."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out_dir = Path(out_dir)
    runs = _train_all(quick)
    n_fd = runs["VAE"]["cfg"].train.fid_samples
    floor = _floor(n_fd)
    _, meta = load_classifier()
    _figures(runs, floor, out_dir)
    headline = _headline(runs, n_fd)
    summary = {"headline": headline, "likelihood": "Bernoulli on digits binarized at 0.5, nats per image",
               "fd_samples": n_fd, "fd_floor": floor,
               "classifier_test_accuracy": meta["test_accuracy"], "quick": quick,
               "runs": {k: {"config": v["config"], "records": v["records"]}
                        for k, v in runs.items()}}
    atomic_write_text(out_dir / "vae.json", json.dumps(summary, indent=1) + "\n")
    return report(summary, {k: v["cfg"] for k, v in runs.items()})


def _fd_reading(head: dict) -> str:
    """Whether the sampling spread separates the two models' FD (one sentence)."""
    v, h = head["models"]["VAE"]["fd"], head["models"]["HVAE"]["fd"]
    if h["max"] < v["min"] or v["max"] < h["min"]:
        better = "HVAE" if h["max"] < v["min"] else "VAE"
        return f"On FD the {better} is lower on every sampling seed."
    return (f"On FD the ranges overlap (VAE {v['min']:.2f} to {v['max']:.2f}, HVAE {h['min']:.2f} to "
            f"{h['max']:.2f}), so a single draw of samples from each model cannot rank the two.")


def report(summary: dict, cfgs: dict) -> str:
    """The Markdown section from ``vae.json``'s content and the run configs."""
    n_fd, floor = summary["fd_samples"], summary["fd_floor"]
    meta = {"test_accuracy": summary["classifier_test_accuracy"]}
    rows, notes = [], []
    head = summary.get("headline")
    for label, r in summary["runs"].items():
        recs = r["records"][1:]
        last = recs[-1]
        best = min(x["fd"] for x in recs)
        peak = max(recs, key=lambda x: x["elbo"])
        kl = ", ".join(f"{last[k]:.2f}" for k in sorted(last) if k.startswith("kl"))
        au = ", ".join(str(int(last[k])) for k in sorted(last) if k.startswith("active"))
        h = head["models"][label] if head else None
        rows.append(f"| {label} | {last['step']} | {last['wall_time']:.1f} | "
                    f"{fmt_spread(h['elbo'], 2) if h else 'n/a'} | "
                    f"{fmt_spread(h['fd'], 2) if h else 'n/a'} | {last['elbo']:.2f} "
                    f"| {peak['elbo']:.2f} (step {peak['step']}) | {last['iwae100']:.2f} "
                    f"| {last['iwae100'] - last['elbo']:.2f} | {kl} | {au} | {last['fd']:.2f} "
                    f"| {best:.2f} |")
        if peak["step"] < last["step"] and last["iwae100"] >= peak["iwae100"]:
            notes.append(f"{label} at step {peak['step']}, {peak['elbo'] - last['elbo']:.2f} "
                         "nats above its final value")
    v, h = cfgs["VAE"].model, cfgs["HVAE"].model
    return "\n".join([
        "## VAE and hierarchical VAE on digits",
        "",
        "Trained by the shared loop (`scripts/train.py --config configs/vae_digits.yaml`, "
        "`configs/hvae_digits.yaml`) on the 1438-image digits train split; evaluated on the "
        "359-image test split. Likelihood: **Bernoulli on digits binarized at 0.5**, so bounds "
        "are nats per 64-pixel image (higher is better). The Fréchet digits distance (FD, lower "
        f"is better) compares {n_fd} samples (decoder means) with the binarized test split in "
        "the 32-d features of the committed digits classifier "
        f"(test accuracy {meta['test_accuracy']:.4f}); its floor, {n_fd} train images against "
        f"the same test split, is **{floor:.2f}**.",
        "",
        f"VAE: latent {v.latent_dim}, MLP {list(v.hidden)}. HVAE: latents {list(h.latent_dims)} "
        f"(z_1 next to x), MLP {list(h.hidden)} per conditional, KL warm-up over "
        f"{h.kl_warmup_steps} steps, free bits {h.free_bits} nats per layer. Both: Adam, lr "
        f"{cfgs['VAE'].train.lr}, batch {cfgs['VAE'].train.batch_size}.",
        "",
        "| model | steps | train time (s) | test ELBO, final model | FD, final model | "
        "test ELBO (logged) | best test ELBO | test IWAE-100 | "
        "IWAE-100 - ELBO | KL per layer | active units per layer | FD (logged, final) | "
        "FD (logged, best) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        (f"Headline columns (test ELBO and FD of the final model): {head['what']}; the spread "
         "therefore says how much a figure moves with the sampling and evaluation noise of one "
         "model, not how much it moves between training runs (not measured here). The other "
         "columns are the training loop's last (and best) logged evaluation, one draw each. "
         + _fd_reading(head) if head else "The FD and ELBO columns are single evaluations."),
        "",
        *([f"The test ELBO peaks before training ends ({'; '.join(notes)}) while IWAE-100 "
           "keeps rising: the gap "
           "between the bounds widens, consistent with an encoder that generalizes worse than "
           "the decoder on the small train split (the amortization gap, Cremer et al. 2018), "
           "which the importance weights partly correct.", ""] if notes else []),
        "![bounds and FD against time](vae_curves.png)",
        "",
        "`vae_curves.png`: left, test ELBO (solid) and IWAE-100 (dashed) against training "
        "wall time for both models; the IWAE-100 curve lies above the ELBO by the gap the "
        "importance weights close. Right, FD against time on a log scale, with the "
        "train-vs-test floor as a dotted line. `vae_samples.png`: 64 samples (decoder means) "
        "of each model. `vae_recon.png`: 16 test images and their reconstructions (decoder "
        "mean at the posterior mean). Wall times exclude evaluation and were measured on a "
        "shared CPU: compare the two models, not absolute seconds.",
    ])
