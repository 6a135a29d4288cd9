"""Primitive libraries: list, detail, analysis tables, labels of any extraction, figures.

Everything here is read-only, and every computation is a call into `mdssb`: the stored
model is rebuilt with `MDSSB.from_dict`, new extractions are labelled with
`MDSSB.predict`, and figures come from `mdssb.plots`.
"""

from __future__ import annotations

import json
import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Path, Query, Response

from mdssb import MDSSB, preprocess
from service.api.deps import DbSession, Reader
from service.api.errors import ERROR_RESPONSES, Problem, field_problem, found, not_found
from service.api.schemas import (
    ExtractionLabels,
    FourierTable,
    LibraryOut,
    LibrarySummary,
    OccurrenceTable,
    Page,
    PrevalenceTable,
)
from service.store import queries

router = APIRouter(prefix="/v1/libraries", tags=["libraries"], responses=ERROR_RESPONSES)

FIGURE_FORMATS = {"png": "image/png", "svg": "image/svg+xml"}

# Figures that draw extraction signals: the library stores labels, not features.
_NEEDS_FEATURES = ("library", "primitive-", "segmentation-")


# -- the stored model --------------------------------------------------------------------


class _LRU:
    """A small thread-safe least-recently-used cache."""

    def __init__(self, size: int):
        self.size = size
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key, make: Callable):
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()  # outside the lock: parsing a large library takes a while
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value


# Libraries are immutable and their ids are random, so a parsed model never goes stale.
# The models are only read (predict, primitive_spans, plots), never refitted.
_MODELS = _LRU(16)
_SUMMARIES = _LRU(4096)


def _library(session, library_id: str):
    return found(queries.get_library(session, library_id), "library", library_id)


def _model(row) -> MDSSB:
    return _MODELS.get(row.id, lambda: MDSSB.from_dict(json.loads(row.model)))


def unknown_figure(detail: str) -> Problem:
    return Problem(404, "Not found", detail, [{"field": "name", "detail": detail}])


def _finite(value):
    """``value`` with NaN and infinities replaced by None (JSON has no such numbers)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _summary(row) -> dict:
    def make():
        model = _model(row)
        return {"m_sim": float(model.m_sim_), "n_primitives": len(model.primitives_),
                "kinds": [p.kind for p in model.primitives_]}

    facts = _SUMMARIES.get(row.id, make)
    return {"id": row.id, "job_id": row.job_id, "created_at": row.created_at,
            "params": row.params, "n_extractions": len(row.extraction_ids), **facts}


def _features(model: MDSSB, tooth_frame, arrays) -> np.ndarray:
    """One recording's features with the library's own preprocessing."""
    settings = {"channels": list(model.channels_), "fs": model.fs,
                **(model.preprocessing_ or {})}
    return preprocess(tooth_frame=tooth_frame, **settings, **arrays)


# -- list and detail ---------------------------------------------------------------------


@router.get("", response_model=Page[LibrarySummary])
def list_libraries(session: DbSession, _: Reader,
                   limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                   offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0):
    rows, total = queries.list_libraries(session, limit, offset)
    return {"items": [_summary(row) for row in rows], "total": total}


@router.get("/{library_id}", response_model=LibraryOut)
def get_library(library_id: str, session: DbSession, _: Reader):
    row = _library(session, library_id)
    model = _model(row)
    ids = row.extraction_ids
    primitives = []
    for p in model.primitives_:
        primitives.append({
            "id": p.id, "labels": list(p.labels), "kind": p.kind, "length": p.length,
            "n_instances": len(p.instances), "duration_s": p.duration_s,
            "energy_share": p.energy_share, "mean_curve": p.mean_curve.tolist(),
            "spread": p.spread.tolist(),
            "instances": [{"extraction_id": ids[i.extraction], "extraction_index": i.extraction,
                           "start": i.start, "end": i.end} for i in p.instances],
        })
    return {
        "id": row.id, "job_id": row.job_id, "created_at": row.created_at, "params": row.params,
        "extraction_ids": ids, "groups": row.groups, "m_sim": float(model.m_sim_),
        # The stability report holds NaN when no bootstrap was run.
        "m_sim_search": _finite(model.m_sim_search_), "stability": _finite(model.stability_),
        "n_clusters": len(model.clusters_), "cluster_sizes": model.cluster_sizes_.tolist(),
        "channels": list(model.channels_), "preprocessing": model.preprocessing_,
        "primitives": primitives,
    }


# -- analysis tables ---------------------------------------------------------------------


@router.get("/{library_id}/prevalence", response_model=PrevalenceTable)
def get_prevalence(library_id: str, session: DbSession, _: Reader):
    """Per tooth group, the share of its samples each primitive explains (``values[g][p]``),
    with bootstrap confidence intervals."""
    return _finite(_library(session, library_id).prevalence)


@router.get("/{library_id}/occurrence", response_model=OccurrenceTable)
def get_occurrence(library_id: str, session: DbSession, _: Reader):
    """Per primitive, the share of its instances in each tooth group (``values[p][g]``)."""
    return _finite(_library(session, library_id).occurrence)


@router.get("/{library_id}/fourier", response_model=FourierTable)
def get_fourier(library_id: str, session: DbSession, _: Reader):
    """The Fourier + KDE baseline per tooth group and channel."""
    return _finite(_library(session, library_id).fourier)


# -- labels ------------------------------------------------------------------------------


@router.get("/{library_id}/extractions/{extraction_id}/labels", response_model=ExtractionLabels)
def get_labels(library_id: str, extraction_id: str, session: DbSession, _: Reader):
    """Segment labels and primitive spans of any stored extraction.

    One the library was built from answers with its training labels (``source:
    "training"``, even if it was deleted since); any other is preprocessed the way the
    library was and labelled with its clusters (``source: "predicted"``).
    """
    row = _library(session, library_id)
    model = _model(row)
    index = _training_index(row, model, extraction_id)
    if index is not None:
        labels, n_samples, source = (model.segment_labels_[index], model.n_samples_[index],
                                     "training")
    else:
        extraction = queries.get_extraction(session, extraction_id)
        if extraction is None:
            raise not_found("extraction", extraction_id)
        arrays = queries.extraction_samples(session, extraction_id)
        _end_reading(session)
        try:
            features = _features(model, extraction.tooth_frame, arrays)
        except ValueError as exc:
            raise field_problem("extraction_id", f"cannot be labelled: {exc}") from None
        labels, n_samples, source = model.predict([features])[0], len(features), "predicted"
    return {
        "library_id": row.id, "extraction_id": extraction_id, "source": source,
        "l_seg": model.l_seg, "n_samples": int(n_samples),
        "segment_labels": np.asarray(labels).tolist(),
        "primitive_spans": model.primitive_spans([labels])[0],
    }


def _training_index(row, model, extraction_id: str) -> int | None:
    if not hasattr(model, "segment_labels_"):
        return None  # stored without training labels: label it like a new one
    try:
        return row.extraction_ids.index(extraction_id)
    except ValueError:
        return None


# -- figures -----------------------------------------------------------------------------

FIGURE_RESPONSES = {
    200: {
        "description": "The figure as PNG (150 dpi) or SVG.",
        "content": {"image/png": {"schema": {"type": "string", "format": "binary"}},
                    "image/svg+xml": {"schema": {"type": "string"}}},
    },
    409: {**ERROR_RESPONSES[409],
          "description": "The extraction a segmentation draws was deleted since the library "
                         "was built"},
    501: {**ERROR_RESPONSES[500],
          "description": "matplotlib (the mdssb[plots] extra) is not installed"},
}


@router.get("/{library_id}/figures/{name}", response_class=Response,
            responses=FIGURE_RESPONSES)
def get_figure(library_id: str,
               name: Annotated[str, Path(max_length=64,
                                         pattern=r"^[a-z]+(-[0-9]+)?(\.(png|svg))?$")],
               session: DbSession, _: Reader,
               format: Literal["png", "svg"] | None = None):
    """A figure of the library by name: ``library``, ``primitive-<id>``, ``occurrence``,
    ``prevalence``, ``fourier`` or ``segmentation-<index>`` (index into the library's
    ``extraction_ids``), with an optional ``.png``/``.svg`` suffix or ``?format=``
    (default PNG; the suffix decides when both are given)."""
    stem, fmt = figure_format(name, format)
    plots = plotting()

    row = _library(session, library_id)
    model = _model(row)
    key = stem.strip().lower()
    valid = plots.available_figures(model, n_extractions=len(row.extraction_ids))
    if key not in valid:
        raise unknown_figure(f"no figure {stem!r}; valid names: "
                                 f"{_describe_names(valid, len(row.extraction_ids))}")
    kw: dict = {}
    if key == "prevalence":
        kw["table"] = row.prevalence
    elif key == "fourier":
        kw["table"] = row.fourier
    features = None
    if key.startswith(_NEEDS_FEATURES):
        drawn = sorted(_drawn_extractions(key, model))
        recordings = queries.recordings(session, [row.extraction_ids[k] for k in drawn])
        _end_reading(session)
        features = _training_features(row, model, drawn, recordings,
                                      required=key.startswith("segmentation-"))
    _end_reading(session)
    fig = plots.figure(key, model, features, row.groups, **kw)
    return Response(plots.render(fig, fmt), media_type=FIGURE_FORMATS[fmt],
                    headers={"Cache-Control": "private, max-age=3600"})


def figure_format(name: str, format: str | None) -> tuple[str, str]:
    """A figure name's stem and format: its ``.png``/``.svg`` suffix, else ``format``,
    else PNG (a suffix decides when both are given: the contract allows both)."""
    stem, dot, suffix = name.rpartition(".")
    if not dot:
        return name, format or "png"
    if suffix.lower() not in FIGURE_FORMATS:
        raise field_problem("name", f"unknown format suffix {suffix!r}; use .png or .svg")
    return stem, suffix.lower()


def plotting():
    """`mdssb.plots`, or 501 when matplotlib (the plots extra) is not installed."""
    try:
        from mdssb import plots
    except ImportError as exc:
        raise Problem(501, "Not implemented", str(exc)) from None
    return plots


def _describe_names(valid: list[str], n_extractions: int) -> str:
    fixed = [n for n in valid if not n.startswith(("primitive-", "segmentation-"))]
    pids = [n.split("-", 1)[1] for n in valid if n.startswith("primitive-")]
    parts = fixed + [f"primitive-<id> (id in {', '.join(pids)})" if pids
                     else "primitive-<id> (none: the library has no primitives)"]
    if n_extractions:
        parts.append(f"segmentation-<index> (index in 0..{n_extractions - 1})")
    return ", ".join(parts)


def _drawn_extractions(key: str, model: MDSSB) -> set[int]:
    """Indices of the training extractions whose signals the figure draws."""
    if key.startswith("segmentation-"):
        return {int(key.split("-", 1)[1])}
    primitives = model.primitives_
    if key.startswith("primitive-"):
        pid = int(key.split("-", 1)[1])
        primitives = [p for p in primitives if p.id == pid]
    return {i.extraction for p in primitives for i in p.instances}


def _end_reading(session) -> None:
    """End the read transaction before seconds of computing: on SQLite every transaction
    holds the write lock (BEGIN IMMEDIATE), and nothing is written here."""
    session.commit()


def _training_features(row, model: MDSSB, needed: list[int], recordings,
                       required: bool = False) -> list[np.ndarray]:
    """The training features the figure draws, recomputed from their stored samples.

    The library stores labels, not features, so they are preprocessed again with the
    library's settings (``recordings``: `queries.recordings` of the ``needed`` training
    indices). Fine for now (a few extractions' worth of work per figure, and their raw
    samples held at once); a large library would want the features stored or cached.
    Extractions not drawn get an empty
    placeholder (the figures index features by training index and read only the ones
    they draw); so does a drawn one deleted since, or one whose features no longer match
    the training length (its instances are left out), unless it is ``required``.
    """
    ids = row.extraction_ids
    position = {ident: k for k, ident in enumerate(ids)}
    lengths = getattr(model, "n_samples_", None)
    features = [np.empty((0, len(model.channels_))) for _ in ids]
    for ident, _, frame, arrays in recordings:
        k = position[ident]
        try:
            x = _features(model, frame, arrays)
        except ValueError:
            continue
        if lengths is None or len(x) == lengths[k]:
            features[k] = x
    missing = [k for k in needed if len(features[k]) == 0]
    if required and missing:
        k = missing[0]
        detail = (f"extraction {ids[k]!r} (index {k}) of this library was deleted or "
                  "changed since; it cannot be drawn")
        raise Problem(409, "Conflict", detail, [{"field": "name", "detail": detail}])
    return features
