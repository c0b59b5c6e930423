"""Shared test settings.

Single-threaded torch keeps timings stable on shared machines. Setting
``DC_SEED_OFFSET=k`` re-runs the statistical tests under other seeds: every
seeded ``sample(...)`` call and ``_x0(...)`` start in the test modules is
shifted by ``k`` (used to check that a test passes for nearly all seeds, not
just the committed one).
"""

import functools
import os

import pytest
import torch

torch.set_num_threads(1)

SEED_OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))


def _shift(fn, key):
    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        if key in kwargs and isinstance(kwargs[key], int):
            kwargs[key] += SEED_OFFSET
        return fn(*args, **kwargs)
    return wrapped


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(session, config, items):
    if not SEED_OFFSET:
        return
    for module in {item.module for item in items if item.module is not None}:
        for name, key in (("sample", "seed"), ("_x0", "seed")):
            fn = getattr(module, name, None)
            if callable(fn) and not getattr(fn, "_shifted", False):
                shifted = _shift(fn, key)
                shifted._shifted = True
                setattr(module, name, shifted)
