"""Image files: float32 PFM (HDR) read/write, tonemapped PNG, all written atomically.

PFM stores rows bottom-to-top; our images are ``(H, W, 3)`` with row 0 at the
top, so rows are flipped on the way in and out. Files are written to a
temporary name and renamed, so a reader never sees half an image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..atomic import atomic_write_bytes

__all__ = ["write_pfm", "read_pfm", "write_png", "tonemap", "atomic_write_bytes"]


def write_pfm(path, image) -> None:
    """Save an ``(H, W, 3)`` image as little-endian float32 PFM."""
    img = np.asarray(image.detach().cpu() if isinstance(image, torch.Tensor) else image,
                     dtype="<f4")
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image: expected shape (H, W, 3), got {img.shape}")
    h, w, _ = img.shape
    header = f"PF\n{w} {h}\n-1.0\n".encode()
    atomic_write_bytes(path, header + np.ascontiguousarray(img[::-1]).tobytes())


def read_pfm(path) -> torch.Tensor:
    """Load a colour PFM as an ``(H, W, 3)`` float32 tensor (row 0 at the top)."""
    data = Path(path).read_bytes()
    parts, pos = [], 0
    while len(parts) < 4:                       # "PF", width, height, scale
        while data[pos:pos + 1].isspace():
            pos += 1
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        parts.append(data[pos:end].decode())
        pos = end
    pos += 1
    if parts[0] != "PF":
        raise ValueError(f"{path}: not a colour PFM file")
    w, h, scale = int(parts[1]), int(parts[2]), float(parts[3])
    img = np.frombuffer(data, dtype="<f4" if scale < 0 else ">f4", count=w * h * 3, offset=pos)
    return torch.from_numpy(img.reshape(h, w, 3)[::-1].astype(np.float32).copy())


def tonemap(image: torch.Tensor, exposure: float = 1.0) -> np.ndarray:
    """sRGB 8-bit ``(H, W, 3)`` from linear radiance: clamp to [0, 1], then the sRGB curve."""
    x = (image.detach().cpu().double() * exposure).clamp(0.0, 1.0).nan_to_num(0.0)
    srgb = torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.pow(1.0 / 2.4) - 0.055)
    return (srgb * 255.0 + 0.5).clamp(0, 255).to(torch.uint8).numpy()


def write_png(path, image: torch.Tensor, exposure: float = 1.0) -> None:
    """Save the tonemapped ``(H, W, 3)`` image as PNG (atomically)."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    plt.imsave(buf, tonemap(image, exposure), format="png")
    atomic_write_bytes(path, buf.getvalue())
