"""Image data: digits ships with scikit-learn, MNIST-style folders are read, never fetched."""

import struct

import pytest
import torch

from diffusion_course.data import DataConfig, load_dataset, load_digits_split


def test_digits_split_is_fixed_disjoint_and_scaled():
    tr, te = load_dataset(DataConfig())
    assert tr.shape == (1438, 1, 8, 8) and te.shape == (359, 1, 8, 8)
    assert tr.dtype == torch.float32 and tr.min() == 0 and tr.max() == 1
    tr2, te2 = load_dataset(DataConfig())
    assert torch.equal(tr, tr2) and torch.equal(te, te2)
    other, _ = load_dataset(DataConfig(seed=1))
    assert not torch.equal(tr, other)
    # train and test are a partition of the 1797 images (compare as rows)
    x_tr, y_tr, x_te, y_te = load_digits_split(0, 0.2)
    assert len(x_tr) + len(x_te) == 1797 and len(y_tr) == len(x_tr)
    rows = torch.cat([x_tr, x_te]).reshape(1797, 64)
    from sklearn.datasets import load_digits

    raw = torch.tensor(load_digits().images, dtype=torch.float32).reshape(1797, 64) / 16
    key = lambda m: sorted(map(tuple, m.tolist()))
    assert key(rows) == key(raw)


def test_binarize_signed_and_subsets():
    tr, te = load_dataset(DataConfig(binarize=True, num_train=100, num_test=10))
    assert tr.shape[0] == 100 and te.shape[0] == 10
    assert set(tr.unique().tolist()) == {0.0, 1.0}
    full, _ = load_dataset(DataConfig())
    assert torch.equal(tr, (full[:100] > 0.5).float())
    signed, _ = load_dataset(DataConfig(pixel_range="signed"))
    assert torch.equal(signed, 2 * full - 1)
    with pytest.raises(ValueError, match="images only"):
        DataConfig(name="two_moons", binarize=True)


def test_toy_sets_have_separate_train_and_test_streams():
    tr, te = load_dataset(DataConfig(name="eight_gaussians", num_train=50, num_test=20))
    tr2, te2 = load_dataset(DataConfig(name="eight_gaussians", num_train=80, num_test=20))
    assert tr.shape == (50, 2) and tr2.shape == (80, 2) and torch.equal(te, te2)


def test_missing_mnist_folder_says_what_to_put_where(tmp_path):
    cfg = DataConfig(name="mnist", root=str(tmp_path))
    with pytest.raises(ValueError, match=r"data\.root: mnist not found.*train-images-idx3-ubyte"
                                         r".*MNIST/raw"):
        load_dataset(cfg)
    with pytest.raises(ValueError, match=r"FashionMNIST/raw"):
        load_dataset(DataConfig(name="fashion_mnist", root=str(tmp_path)))


def _write_idx(path, array, is_images):
    path.parent.mkdir(parents=True, exist_ok=True)
    header = struct.pack(">I", 0x0803 if is_images else 0x0801)
    header += b"".join(struct.pack(">I", s) for s in array.shape)
    path.write_bytes(header + array.to(torch.uint8).numpy().tobytes())


def test_mnist_from_a_local_folder(tmp_path):
    pytest.importorskip("torchvision")
    raw = tmp_path / "MNIST" / "raw"
    gen = torch.Generator().manual_seed(0)
    imgs = torch.randint(0, 256, (12, 28, 28), generator=gen)
    _write_idx(raw / "train-images-idx3-ubyte", imgs, True)
    _write_idx(raw / "train-labels-idx1-ubyte", torch.arange(12) % 10, False)
    _write_idx(raw / "t10k-images-idx3-ubyte", imgs[:5], True)
    _write_idx(raw / "t10k-labels-idx1-ubyte", torch.arange(5), False)
    tr, te = load_dataset(DataConfig(name="mnist", root=str(tmp_path)))
    assert tr.shape == (12, 1, 28, 28) and te.shape == (5, 1, 28, 28)
    torch.testing.assert_close(tr[:, 0], imgs.float() / 255)
