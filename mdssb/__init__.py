"""MDSSB: movement primitives of tooth extraction.

A numpy/scipy implementation of multidimensional self-supervised bootstrapping: cut
preprocessed recordings into fixed-length segments, cluster them by mean-centred MSE,
and mine the recurring label sequences as movement primitives.

>>> from mdssb import MDSSB, preprocess_many, synthetic
>>> library = synthetic.library(20, seed=1)
>>> features = preprocess_many(library)
>>> model = MDSSB(m_sim="auto").fit(features)
"""

from . import analysis, mining, synthetic, teeth
from ._auto import adjusted_rand_index
from ._errors import InputError
from ._model import MDSSB
from ._preprocess import (
    CHANNELS,
    DEFAULT_CHANNELS,
    SAMPLE_ARRAYS,
    Recording,
    preprocess,
    preprocess_many,
    validate_recording,
)
from ._primitive import Instance, Primitive
from ._sweep import sweep

__all__ = [
    "MDSSB",
    "CHANNELS",
    "DEFAULT_CHANNELS",
    "Instance",
    "InputError",
    "Primitive",
    "Recording",
    "SAMPLE_ARRAYS",
    "adjusted_rand_index",
    "analysis",
    "mining",
    "preprocess",
    "preprocess_many",
    "sweep",
    "synthetic",
    "teeth",
    "validate_recording",
]

__version__ = "0.1.0"
