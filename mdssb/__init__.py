"""MDSSB: movement primitives of tooth extraction.

A numpy/scipy implementation of multidimensional self-supervised bootstrapping: cut
preprocessed recordings into fixed-length segments, cluster them by mean-centred MSE,
and mine the recurring label sequences as movement primitives. docs/algorithm.md
describes every step and its parameters.

What the clustering compares of each segment is ``MDSSB(representation=...)``, one of
`REPRESENTATIONS` (the paper's mean-centred "shape" by default).

The preprocessing steps `preprocess` chains are public one by one
(`validate_recording`, `to_tooth_frame`, `continuous_quaternions`, `resample_uniform`,
`feature_matrix`, `rotation_features`, `lowpass`, `smooth`), so a researcher can
inspect or replace any of them.

Examples
--------
>>> from mdssb import MDSSB, preprocess_many, synthetic
>>> library = synthetic.library(6, seed=1)
>>> features = preprocess_many(library)
>>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
>>> sorted({p.kind for p in model.primitives_})
['rock', 'twist']
"""

from . import analysis, mining, synthetic, teeth
from ._auto import adjusted_rand_index
from ._errors import InputError
from ._model import MDSSB
from ._preprocess import (
    CHANNEL_LABELS,
    CHANNELS,
    DEFAULT_CHANNELS,
    SAMPLE_ARRAYS,
    Recording,
    continuous_quaternions,
    feature_matrix,
    lowpass,
    preprocess,
    preprocess_many,
    resample_uniform,
    rotation_features,
    smooth,
    to_tooth_frame,
    validate_recording,
)
from ._primitive import Instance, Primitive
from ._represent import REPRESENTATIONS
from ._sweep import sweep

__all__ = [
    "MDSSB",
    "CHANNELS",
    "CHANNEL_LABELS",
    "DEFAULT_CHANNELS",
    "Instance",
    "InputError",
    "Primitive",
    "REPRESENTATIONS",
    "Recording",
    "SAMPLE_ARRAYS",
    "adjusted_rand_index",
    "analysis",
    "continuous_quaternions",
    "feature_matrix",
    "lowpass",
    "mining",
    "preprocess",
    "preprocess_many",
    "resample_uniform",
    "rotation_features",
    "smooth",
    "sweep",
    "synthetic",
    "teeth",
    "to_tooth_frame",
    "validate_recording",
]

__version__ = "0.1.0"
