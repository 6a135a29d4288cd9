"""The work of a job, wherever it runs: a primitive library or a sweep's scores from
extractions preprocessed chunk by chunk. No web code and no queries.

Everything algorithmic is a call into `mdssb`; this module only gathers inputs and
shapes the outputs for storage.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from mdssb import MDSSB, analysis, preprocess_many, sweep
from service.jobs.params import JobParams, SweepGrid
from service.store.states import JobKind

#: Extractions preprocessed together: enough to share the fixed cost of the rotation
#: operations (see mdssb.preprocess_many), few enough to keep progress moving, the
#: samples in flight bounded, and the chunks many enough to spread over a cluster.
CHUNK = 50
#: A job's progress at the end of each stage: the extractions read and preprocessed, the
#: model fitted, the analyses done (the result's write brings it to 1).
PREPROCESSED, FITTED, ANALYSED = 0.6, 0.85, 0.95
STAGES = (PREPROCESSED, FITTED, ANALYSED)
#: Below this many extractions ``n_shards="auto"`` keeps the paper's single pass.
SHARD_FROM = 2000
#: Extractions per shard of ``n_shards="auto"`` above that.
SHARD_SIZE = 1000


def shards_for(params: JobParams, n_extractions: int) -> int:
    """The number of leader-clustering shards a job uses (see `JobParams.n_shards`)."""
    if params.n_shards != "auto":
        return params.n_shards
    return 1 if n_extractions < SHARD_FROM else n_extractions // SHARD_SIZE


def chunk_features(recordings, params: JobParams) -> list:
    """The preprocessed features of some recordings (one chunk of a job).

    Parameters
    ----------
    recordings : list of (id, group, tooth_frame, arrays)
    params : JobParams
    """
    return preprocess_many([{**arrays, "tooth_frame": frame}
                            for _, _, frame, arrays in recordings], **params.preprocessing())


def preprocessed_chunk(recordings, params: JobParams) -> tuple[list, list, list]:
    """``(ids, groups, features)`` of some recordings: one chunk as `compute` takes it."""
    return ([r[0] for r in recordings], [r[1] for r in recordings],
            chunk_features(recordings, params))


def fit_library(ids: list[str], groups: list[str], features: list, params: JobParams,
                progress: Callable[[float], None] = lambda fraction: None,
                map_=map) -> dict:
    """Fit and analyse preprocessed extractions; the fields of a `Library` row.

    Parameters
    ----------
    ids, groups : list of str
        Each extraction's id and tooth group, in fit order.
    features : list of ndarray
        Each extraction's features (`chunk_features`).
    params : JobParams
    progress : callable
        Called with the fraction done (`FITTED`, then `ANALYSED`: preprocessing is the
        part up to `PREPROCESSED`).
    map_ : callable
        Runs the shards of a sharded fit (an executor's map: in parallel).
    """
    model = MDSSB(l_seg=params.l_seg, m_sim=params.m_sim, q=params.q,
                  min_cluster_size=params.min_cluster_size, n_iter=params.n_iter,
                  n_bootstrap=params.n_bootstrap, n_shards=shards_for(params, len(features)),
                  representation=params.representation)
    model.fit(features, channels=params.channels, preprocessing=params.preprocessing(),
              map_=map_)
    progress(FITTED)
    result = {
        "params": params.model_dump(),
        "extraction_ids": list(ids),
        "groups": list(groups),
        "model": json.dumps(model.to_dict()),
        "prevalence": prevalence_tables(model, groups),
        "occurrence": analysis.occurrence(model.primitives_, groups, model.sample_labels_),
        "fourier": analysis.fourier_baseline(features, groups, params.channels),
    }
    progress(ANALYSED)
    return result


def prevalence_tables(model: MDSSB, groups: list[str]) -> dict:
    """The prevalence table of a fitted library, with the same by movement kind
    (``by_movement``: what live feedback compares a student with)."""
    table = analysis.prevalence(model.sample_labels_, groups, len(model.primitives_))
    table["by_movement"] = analysis.prevalence_by_movement(
        model.sample_labels_, groups, [p.kind for p in model.primitives_])
    return table


def score_grid(ids: list[str], features: list, params: JobParams, grid: SweepGrid,
               map_=map) -> dict:
    """Fit and score every point of a sweep's grid; the fields of a `Sweep` row.

    The points are independent: an executor's ``map_`` runs them in parallel.
    """
    rows = sweep(features, l_seg=grid.l_seg, m_sim=grid.m_sim, q=grid.q,
                 representation=grid.representation, n_bootstrap=params.n_bootstrap,
                 min_cluster_size=params.min_cluster_size, n_iter=params.n_iter, map_=map_)
    return {"params": params.model_dump(), "grid": grid.model_dump(),
            "extraction_ids": list(ids), "rows": rows}


def compute(kind: JobKind, params: JobParams, grid: SweepGrid | None, ids: list[str], chunks,
            progress: Callable[[float], None] = lambda fraction: None, map_=map,
            sweep_map=map) -> dict:
    """The work of a job wherever it runs: the fields of its `Library` or `Sweep` row.

    Parameters
    ----------
    kind : JobKind
    params : JobParams
    grid : SweepGrid or None
        A sweep's grid.
    ids : list of str
        The extractions asked for, in fit order.
    chunks : iterable of (ids, groups, features)
        Those extractions preprocessed, chunk by chunk and in order (ones deleted since
        may be missing).
    progress : callable
        Called with the fraction done as the work goes.
    map_, sweep_map : callable
        Run the shards of a sharded fit and the points of a sweep (an executor's map:
        in parallel).
    """
    if not ids:
        raise ValueError("filter: no extraction matches")
    found, groups, features = [], [], []
    for part_ids, part_groups, part in chunks:
        found += part_ids
        groups += part_groups
        features += part
        progress(PREPROCESSED * len(found) / len(ids))
    if not found:
        raise ValueError("filter: no extraction matches (all were deleted)")
    if kind == JobKind.SWEEP:
        fields = score_grid(found, features, params, grid, sweep_map)
        progress(ANALYSED)
        return fields
    return fit_library(found, groups, features, params, progress, map_)


def build_library(recordings, params: JobParams,
                  progress: Callable[[float], None] = lambda fraction: None) -> dict:
    """Preprocess, fit and analyse recordings held in memory (`fit_library`'s fields).

    Parameters
    ----------
    recordings : list of (id, group, tooth_frame, arrays)
        ``arrays`` holds t, position, quaternion, force, torque; in fit order.
    params : JobParams
    progress : callable
        Called with the fraction done (0..1) as the work goes.
    """
    chunks = (preprocessed_chunk(recordings[lo:lo + CHUNK], params)
              for lo in range(0, len(recordings), CHUNK))
    return compute(JobKind.LIBRARY, params, None, [r[0] for r in recordings], chunks, progress)
