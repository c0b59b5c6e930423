"""Shared test settings: deterministic, single-threaded torch for stable timing."""

import torch

torch.set_num_threads(1)
