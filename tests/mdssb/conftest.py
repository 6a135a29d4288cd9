"""Fixtures the library's figure tests share."""

import pytest

from mdssb import MDSSB, preprocess, synthetic


@pytest.fixture(scope="module")
def figure_library():
    """12 synthetic extractions and a model of them with a few primitives."""
    lib = synthetic.library(12, seed=3)
    features = [preprocess(e) for e in lib]
    groups = [e.group for e in lib]
    model = MDSSB(m_sim=5e-4).fit(features)
    assert len(model.primitives_) >= 3, "the figures need a model with a few primitives"
    return lib, features, groups, model
