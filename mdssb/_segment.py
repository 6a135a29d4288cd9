"""Segmentation and the segment distance: the first steps of MDSSB (docs/algorithm.md)."""

from __future__ import annotations

import numpy as np

__all__ = ["segment", "mean_centre", "mse", "pairwise_mse"]


def segment(features, l_seg: int) -> np.ndarray:
    """Cut one extraction into non-overlapping windows of ``l_seg`` samples from sample 0.

    A tail shorter than ``l_seg`` is left out (it stays unlabelled).

    Parameters
    ----------
    features : array_like, shape (T, D)
    l_seg : int

    Returns
    -------
    ndarray, shape (T // l_seg, l_seg, D)

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._segment import segment
    >>> segment(np.zeros((250, 3)), 100).shape
    (2, 100, 3)
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"features: expected a (T, D) array per extraction, got shape {x.shape}")
    n = len(x) // l_seg
    return x[: n * l_seg].reshape(n, l_seg, x.shape[1])


def mean_centre(segments) -> np.ndarray:
    """Remove each segment's per-channel mean (axis 1), so only the shape is compared.

    Examples
    --------
    >>> from mdssb._segment import mean_centre
    >>> mean_centre([[[1.0], [3.0]]]).tolist()
    [[[-1.0], [1.0]]]
    """
    s = np.asarray(segments, dtype=np.float64)
    return s - s.mean(axis=-2, keepdims=True)


def mse(a, b) -> np.ndarray:
    """The paper's Eq. 1: mean squared difference over all ``D * l_seg`` values.

    Broadcasts over leading axes; the last two are (l_seg, D).

    Examples
    --------
    >>> from mdssb._segment import mse
    >>> float(mse([[0.0, 0.0], [0.0, 0.0]], [[1.0, 1.0], [1.0, 3.0]]))
    3.0
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.mean(d * d, axis=(-2, -1))


def pairwise_mse(a, b=None) -> np.ndarray:
    """MSE between every segment of ``a`` (N, l_seg, D) and of ``b`` (M, l_seg, D).

    Uses ``|x|^2 + |y|^2 - 2 x.y`` so the cost is one matrix product; round-off can
    make tiny distances slightly negative, so they are clipped at zero.

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._segment import pairwise_mse
    >>> segments = np.array([[[0.0], [0.0]], [[1.0], [1.0]], [[2.0], [2.0]]])
    >>> pairwise_mse(segments).round(6).tolist()
    [[0.0, 1.0, 4.0], [1.0, 0.0, 1.0], [4.0, 1.0, 0.0]]
    """
    a = np.asarray(a, dtype=np.float64)
    fa = a.reshape(len(a), -1)
    fb = fa if b is None else np.asarray(b, dtype=np.float64).reshape(len(b), -1)
    if fa.shape[1] != fb.shape[1]:
        raise ValueError(
            f"segments: shapes {a.shape[1:]} and {np.shape(b)[1:]} differ; "
            "both sides need the same l_seg and channels"
        )
    na = np.einsum("ij,ij->i", fa, fa)
    nb = na if b is None else np.einsum("ij,ij->i", fb, fb)
    d = na[:, None] + nb[None, :] - 2.0 * (fa @ fb.T)
    np.maximum(d, 0.0, out=d)
    return d / fa.shape[1]
