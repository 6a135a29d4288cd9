"""Parameter sweeps: MDSSB over a grid of ``l_seg``, ``m_sim``, ``q`` and ``representation``.

The study chose its parameters by hand. A sweep fits the library once per grid point
and scores every fit the same way, so a researcher can choose with evidence:

- ``explained``: share of the library's samples that some primitive explains;
- ``n_primitives`` and ``n_clusters``;
- ``compactness``: mean MSE of the clustered segments to their cluster's mean, as a
  fraction of the ``m_sim`` used (0: every segment is its cluster's mean; 1: they sit
  at the threshold on average);
- ``stability``: mean adjusted Rand index between the fit's segment labels and the
  labels that fits on bootstrap resamples of the extractions give them (1: the same
  clusters whatever sample of extractions is drawn).
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

from ._auto import stability
from ._errors import InputError
from ._model import MDSSB, _check_features

__all__ = ["sweep", "sweep_point"]


def sweep(features, *, l_seg=(100,), m_sim=("auto",), q=(0.5,), representation=("shape",),
          n_bootstrap: int = 5, min_cluster_size: int = 3, n_iter: int = 1, fs: float = 100.0,
          random_state=0, map_=map) -> list[dict]:
    """Fit and score MDSSB at every point of a parameter grid.

    Parameters
    ----------
    features : list of ndarray, shape (T_k, D)
        Preprocessed extractions, as for `MDSSB.fit`.
    l_seg, m_sim, q, representation : sequences
        The values to try of each (``m_sim`` may include ``"auto"``); the grid is their
        product, in that order.
    n_bootstrap : int
        Resamples behind each point's ``stability`` (0: not scored, None).
    min_cluster_size, n_iter, fs, random_state
        As for `MDSSB`, the same at every point.
    map_ : callable
        ``map`` by default; an executor's ``map`` (e.g. a process pool's or a Dask
        client's) runs the points in parallel. Each point is independent.

    Returns
    -------
    list of dict
        One row per grid point, in grid order: the parameters, ``m_sim_used``, and the
        scores of the module docstring.

    Raises
    ------
    InputError
        For an empty grid axis or a parameter `MDSSB` refuses, naming it.

    Examples
    --------
    >>> from mdssb import preprocess_many, sweep, synthetic
    >>> features = preprocess_many(synthetic.library(6, seed=1))
    >>> rows = sweep(features, l_seg=[100], m_sim=[5e-4, 1e-3], n_bootstrap=0)
    >>> [(r["l_seg"], r["m_sim"]) for r in rows]
    [(100, 0.0005), (100, 0.001)]
    >>> sorted(rows[0])  # doctest: +NORMALIZE_WHITESPACE
    ['compactness', 'explained', 'kinds', 'l_seg', 'm_sim', 'm_sim_used', 'n_clusters',
     'n_primitives', 'q', 'representation', 'stability']
    >>> all(0 <= r["explained"] <= 1 for r in rows)
    True
    """
    axes = {"l_seg": l_seg, "m_sim": m_sim, "q": q, "representation": representation}
    for name, values in axes.items():
        if isinstance(values, str | bytes) or not np.iterable(values) or len(values) == 0:
            raise InputError(name, f"expected a non-empty list of values, got {values!r}")
    features = _check_features(features)
    point = functools.partial(sweep_point, features, n_bootstrap=n_bootstrap,
                              min_cluster_size=min_cluster_size, n_iter=n_iter, fs=fs,
                              random_state=random_state)
    grid = list(itertools.product(*axes.values()))
    # Every point is checked before any is fitted, so a bad value fails at once.
    for values in grid:
        MDSSB(**dict(zip(axes, values, strict=True)), min_cluster_size=min_cluster_size,
              n_iter=n_iter, fs=fs)._check_params()
    return list(map_(point, *zip(*grid, strict=True)))


def sweep_point(features, l_seg, m_sim, q, representation="shape", *, n_bootstrap: int = 5,
                min_cluster_size: int = 3, n_iter: int = 1, fs: float = 100.0,
                random_state=0) -> dict:
    """Fit MDSSB with one set of parameters and score it (see `sweep`).

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._sweep import sweep_point
    >>> ramp = np.linspace(-1, 1, 10)[:, None]
    >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)
    >>> row = sweep_point([x], 10, 1e-4, 0.5, min_cluster_size=1, n_bootstrap=0)
    >>> row["n_clusters"], row["n_primitives"], row["explained"]
    (2, 1, 1.0)
    """
    model = MDSSB(l_seg=l_seg, m_sim=m_sim, q=q, min_cluster_size=min_cluster_size,
                  n_iter=n_iter, fs=fs, n_bootstrap=0, random_state=random_state,
                  representation=representation)
    model.fit(features)
    labels = np.concatenate(model.segment_labels_)
    distances = np.concatenate(model.segment_distances_)
    clustered = labels >= 0
    n_samples = sum(model.n_samples_)
    explained = sum(int((s >= 0).sum()) for s in model.sample_labels_) / max(n_samples, 1)
    row = {
        "l_seg": l_seg, "m_sim": m_sim, "q": q, "representation": representation,
        "m_sim_used": model.m_sim_,
        "n_clusters": len(model.clusters_), "n_primitives": len(model.primitives_),
        "kinds": [p.kind for p in model.primitives_],
        "explained": float(explained),
        "compactness": (float(distances[clustered].mean() / model.m_sim_)
                        if clustered.any() else None),
        "stability": None,
    }
    if n_bootstrap:
        per_extraction = list(model._segments(features))
        report = stability(per_extraction, model.m_sim_, min_cluster_size, labels,
                           n_bootstrap, random_state, neighbours=False)
        row["stability"] = report["bootstrap_ari_mean"]
    return row
