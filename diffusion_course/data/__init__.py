"""Data: 2-D toy densities (exact log-densities where they exist) and image sets.

``load_dataset(DataConfig(...)) -> (train, test)`` serves the training loop;
the toy densities (``EightGaussians``, ``Checkerboard``, ``TwoMoons``,
``SwissRoll``, ``Pinwheel``) are also targets for the samplers and the EBM.
"""

from diffusion_course.data.datasets import IMAGE_SETS, DataConfig, load_dataset, load_digits_split
from diffusion_course.data.toy import (
    TOY_DENSITIES,
    Checkerboard,
    EightGaussians,
    Pinwheel,
    SwissRoll,
    TwoMoons,
    toy_density,
)

__all__ = [
    "DataConfig",
    "load_dataset",
    "load_digits_split",
    "IMAGE_SETS",
    "TOY_DENSITIES",
    "toy_density",
    "EightGaussians",
    "Checkerboard",
    "TwoMoons",
    "SwissRoll",
    "Pinwheel",
]
