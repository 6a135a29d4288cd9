"""Primitive libraries: list, detail, analysis tables, labels of any extraction, figures.

Everything here is read-only, and every computation is a call into `mdssb`: the stored
model is rebuilt with `MDSSB.from_dict`, new extractions are labelled with
`MDSSB.predict`, and figures come from `mdssb.plots`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Path, Response

from mdssb import CHANNEL_LABELS, MDSSB, analysis, preprocess
from service.api.deps import DbSession, Pagination, Reader, ShortReads
from service.api.errors import ERROR_RESPONSES, Problem, field_problem, found, not_found
from service.api.figures import (
    FIGURE_RESPONSES,
    figure_format,
    figure_response,
    plotting,
    unknown_figure,
)
from service.api.schemas import (
    ExtractionLabels,
    FourierTable,
    LibraryOut,
    LibrarySummary,
    OccurrenceTable,
    Page,
    PrevalenceTable,
)
from service.finite import finite
from service.store import queries
from service.store.library_models import BoundedCache, library_models

router = APIRouter(prefix="/v1/libraries", tags=["libraries"], responses=ERROR_RESPONSES)

# Figures that draw extraction signals: the library stores labels, not features.
_NEEDS_FEATURES = ("library", "primitive-", "segmentation-")


# -- the stored model --------------------------------------------------------------------


def _library(session, library_id: str):
    return found(queries.get_library(session, library_id), "library", library_id)


def _model(row) -> MDSSB:
    return library_models.model(row.id, lambda: row.model)


#: What a listing shows of each library, derived from its model once.
_SUMMARIES: BoundedCache[dict] = BoundedCache(4096)


def _params(row, representation: str) -> dict:
    """The job's parameters, with the representation the model was fitted with (a library
    stored before there was a choice has none in its job's parameters: "shape")."""
    return {**row.params, "representation": representation}


def _summary(row) -> dict:
    def make():
        # Parsed without keeping the model: a listing must not push out of the shared
        # cache the models that live sessions and figures use.
        model = library_models.parse(row.model)
        return {"m_sim": float(model.m_sim_), "n_primitives": len(model.primitives_),
                "kinds": [p.kind for p in model.primitives_],
                "representation": model.representation}

    facts = dict(_SUMMARIES.get(row.id, make))
    return {"id": row.id, "job_id": row.job_id, "created_at": row.created_at,
            "params": _params(row, facts.pop("representation")),
            "n_extractions": len(row.extraction_ids), **facts}


def _features(model: MDSSB, tooth_frame, arrays) -> np.ndarray:
    """One recording's features with the library's own preprocessing."""
    settings = {"channels": list(model.channels_), "fs": model.fs,
                **(model.preprocessing_ or {})}
    return preprocess(tooth_frame=tooth_frame, **settings, **arrays)


# -- list and detail ---------------------------------------------------------------------


@router.get("", response_model=Page[LibrarySummary])
def list_libraries(session: DbSession, _: Reader, paging: Pagination):
    rows, total = queries.list_libraries(session, paging.limit, paging.offset)
    return {"items": [_summary(row) for row in rows], "total": total}


@router.get("/{library_id}", response_model=LibraryOut)
def get_library(library_id: str, session: DbSession, caller: Reader):
    """The library; for a student, the training extractions it does not see (another
    student's) are ``null`` in ``extraction_ids`` and their instances left out."""
    row = _library(session, library_id)
    model = _model(row)
    ids = row.extraction_ids
    seen = queries.seen_extraction_ids(session, ids, caller.student_hash)
    primitives = []
    for p in model.primitives_:
        primitives.append({
            "id": p.id, "name": p.name, "labels": list(p.labels), "kind": p.kind,
            "length": p.length,
            "n_instances": len(p.instances), "duration_s": p.duration_s,
            "energy_share": p.energy_share, "mean_curve": p.mean_curve.tolist(),
            "spread": p.spread.tolist(),
            "instances": [{"extraction_id": ids[i.extraction], "extraction_index": i.extraction,
                           "start": i.start, "end": i.end} for i in p.instances
                          if ids[i.extraction] in seen],
        })
    return {
        "id": row.id, "job_id": row.job_id, "created_at": row.created_at,
        "params": _params(row, model.representation),
        "extraction_ids": [i if i in seen else None for i in ids], "groups": row.groups,
        "m_sim": float(model.m_sim_),
        # The stability report holds NaN when no bootstrap was run.
        "m_sim_search": finite(model.m_sim_search_), "stability": finite(model.stability_),
        "n_clusters": len(model.clusters_), "cluster_sizes": model.cluster_sizes_.tolist(),
        "channels": list(model.channels_),
        "channel_labels": {c: CHANNEL_LABELS.get(c, c) for c in model.channels_},
        "preprocessing": model.preprocessing_, "primitives": primitives,
        "warnings": finite(analysis.evidence_warnings(row.groups, model.primitives_,
                                                        row.prevalence)),
    }


# -- analysis tables ---------------------------------------------------------------------


@router.get("/{library_id}/prevalence", response_model=PrevalenceTable)
def get_prevalence(library_id: str, session: DbSession, _: Reader):
    """Per tooth group, the share of its samples each primitive explains (``values[g][p]``),
    with bootstrap confidence intervals."""
    return finite(_library(session, library_id).prevalence)


@router.get("/{library_id}/occurrence", response_model=OccurrenceTable)
def get_occurrence(library_id: str, session: DbSession, _: Reader):
    """Per primitive, the share of its instances in each tooth group (``values[p][g]``)."""
    return finite(_library(session, library_id).occurrence)


@router.get("/{library_id}/fourier", response_model=FourierTable)
def get_fourier(library_id: str, session: DbSession, _: Reader):
    """The Fourier + KDE baseline per tooth group and channel."""
    return finite(_library(session, library_id).fourier)


# -- labels ------------------------------------------------------------------------------


@router.get("/{library_id}/extractions/{extraction_id}/labels", response_model=ExtractionLabels)
def get_labels(library_id: str, extraction_id: str, read: ShortReads, caller: Reader):
    """Segment labels and primitive spans of any stored extraction.

    One the library was built from answers with its training labels (``source:
    "training"``, even if it was deleted since); any other is preprocessed the way the
    library was and labelled with its clusters (``source: "predicted"``). A student
    gets those of the extractions it sees only (404 for another student's).
    """
    row = read(lambda db: _library(db, library_id))
    _require_seen(read, caller, extraction_id)
    model = _model(row)
    index = _training_index(row, model, extraction_id)
    if index is not None:
        labels, n_samples, source = (model.segment_labels_[index], model.n_samples_[index],
                                     "training")
    else:
        extraction, arrays = read(lambda db: (queries.get_extraction(db, extraction_id),
                                              queries.extraction_samples(db, extraction_id)))
        if extraction is None:
            raise not_found("extraction", extraction_id)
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


def _require_seen(read, caller, extraction_id: str) -> None:
    """404, as for an extraction not stored, unless a student caller sees it (a teacher
    sees every one, a deleted training extraction too)."""
    student = caller.student_hash
    if student is not None and read(
            lambda db: queries.get_extraction(db, extraction_id, student)) is None:
        raise not_found("extraction", extraction_id)


def _training_index(row, model, extraction_id: str) -> int | None:
    if not hasattr(model, "segment_labels_"):
        return None  # stored without training labels: label it like a new one
    try:
        return row.extraction_ids.index(extraction_id)
    except ValueError:
        return None


# -- figures -----------------------------------------------------------------------------

@router.get("/{library_id}/figures/{name}", response_class=Response,
            responses=FIGURE_RESPONSES)
def get_figure(library_id: str,
               name: Annotated[str, Path(max_length=64,
                                         pattern=r"^[a-z]+(-[0-9]+)?(\.(png|svg))?$")],
               read: ShortReads, caller: Reader,
               format: Literal["png", "svg"] | None = None):
    """A figure of the library by name: ``library``, ``primitive-<id>``, ``occurrence``,
    ``prevalence``, ``fourier`` or ``segmentation-<index>`` (index into the library's
    ``extraction_ids``), with an optional ``.png``/``.svg`` suffix or ``?format=``
    (default PNG; the suffix decides when both are given). A student draws the
    segmentation of an extraction it sees only (404 for another student's), and the
    ``library`` and ``primitive-<id>`` figures without the instances of those."""
    stem, fmt = figure_format(name, format)
    plots = plotting()

    row = read(lambda db: _library(db, library_id))
    model = _model(row)
    key = stem.strip().lower()
    valid = plots.available_figures(model, n_extractions=len(row.extraction_ids))
    if key not in valid:
        raise unknown_figure(f"no figure {stem!r}; valid names: "
                             f"{plots.describe_figures(model, len(row.extraction_ids))}")
    kw: dict = {}
    if key in ("prevalence", "library", "occurrence") or key.startswith("primitive-"):
        kw["table"] = row.prevalence  # the warnings name the shares with wide intervals
    elif key == "fourier":
        kw["table"] = row.fourier
    features = None
    if key.startswith("segmentation-"):
        _require_seen(read, caller, row.extraction_ids[int(key.split("-", 1)[1])])
    if key.startswith(_NEEDS_FEATURES):
        drawn = sorted(_drawn_extractions(key, model))
        # A student's figure leaves out what another student recorded.
        recordings = read(lambda db: queries.recordings(db, sorted(
            queries.seen_extraction_ids(db, [row.extraction_ids[k] for k in drawn],
                                        caller.student_hash))))
        features = _training_features(row, model, drawn, recordings,
                                      required=key.startswith("segmentation-"))
    return figure_response(plots.figure(key, model, features, row.groups, **kw), fmt, plots)


def _drawn_extractions(key: str, model: MDSSB) -> set[int]:
    """Indices of the training extractions whose signals the figure draws."""
    if key.startswith("segmentation-"):
        return {int(key.split("-", 1)[1])}
    primitives = model.primitives_
    if key.startswith("primitive-"):
        pid = int(key.split("-", 1)[1])
        primitives = [p for p in primitives if p.id == pid]
    return {i.extraction for p in primitives for i in p.instances}


def _training_features(row, model: MDSSB, needed: list[int], recordings,
                       required: bool = False) -> list[np.ndarray]:
    """The training features the figure draws, recomputed from their stored samples.

    The library stores labels, not features, so they are preprocessed again with the
    library's settings (``recordings``: `queries.recordings` of the ``needed`` training
    indices): a few extractions' worth of work per figure, their raw samples held at
    once. Extractions not drawn get an empty placeholder (the figures index features by
    training index and read only the ones they draw); so does a drawn one deleted since,
    or one whose features no longer match the training length (its instances are left
    out), unless it is ``required``.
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
