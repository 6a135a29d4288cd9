"""Recordings: upload (JSON, CSV, npz), list, metadata, samples, features, delete."""

from __future__ import annotations

import io
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Header, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from mdssb import CHANNELS, preprocess
from service.api import idempotency
from service.api.deps import DbSession, Pagination, Reader, Writer
from service.api.errors import ERROR_RESPONSES, Problem, field_problem, found, not_found
from service.api.schemas import ExtractionOut, FeaturesOut, Page, SamplesOut
from service.ingest import (
    METADATA_KEYS,
    ROS_OPTIONS,
    UploadError,
    parse_csv,
    parse_json,
    parse_mcap,
    parse_npz,
)
from service.store import queries

router = APIRouter(prefix="/v1/extractions", tags=["extractions"], responses=ERROR_RESPONSES)

_ROUTE = "POST /v1/extractions"
_NPZ = ("application/x-npz", "application/octet-stream", "application/npz")

def _rows(width: int, name: str) -> dict:
    return {"type": "array", "minItems": 1, "description": name, "items": {
        "type": "array", "minItems": width, "maxItems": width, "items": {"type": "number"}}}


# The JSON body as OpenAPI describes it. What JSON Schema cannot say is checked on
# arrival (service.ingest): equal lengths, strictly increasing t, unit quaternions.
_JSON_BODY = {
    "type": "object",
    "required": ["tooth", "operator", "operator_level", "successful", "samples"],
    "additionalProperties": False,
    "properties": {
        "tooth": {"type": "integer", "minimum": 11, "maximum": 85, "description": "FDI code"},
        "operator": {"type": "string", "minLength": 1, "maxLength": 200},
        "operator_level": {"enum": ["expert", "student"]},
        "successful": {"type": "boolean"},
        "specimen": {"type": "string", "maxLength": 200},
        "notes": {"type": "string", "maxLength": 10000},
        "tooth_frame": {"type": ["object", "null"], "properties": {
            "position": {"type": "array", "items": {"type": "number"}, "minItems": 3,
                         "maxItems": 3},
            "quaternion": {"type": "array", "items": {"type": "number"}, "minItems": 4,
                           "maxItems": 4}}, "required": ["position", "quaternion"]},
        "samples": {
            "type": "object", "additionalProperties": False,
            "required": ["t", "position", "quaternion", "force", "torque"],
            "properties": {
                "t": {"type": "array", "minItems": 1, "items": {"type": "number"},
                      "description": "seconds, strictly increasing"},
                "position": _rows(3, "metres"), "quaternion": _rows(4, "w, x, y, z"),
                "force": _rows(3, "newtons"), "torque": _rows(3, "newton metres"),
            },
        },
    },
}

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": _JSON_BODY},
            "text/csv": {"schema": {"type": "string"}},
            "application/x-npz": {"schema": {"type": "string", "format": "binary"}},
            "application/x-mcap": {"schema": {"type": "string", "format": "binary"}},
        },
        "description": "The JSON body of docs/api.md; or CSV (header t,px,py,pz,qw,qx,qy,qz,"
                       "fx,fy,fz,tx,ty,tz), an .npz of arrays or a rosbag2 recording as one "
                       ".mcap file (docs/ros2.md: query parameters pose_topic, wrench_topic, "
                       "frame_id), with the metadata as query parameters.",
    }
}


def _parse(content_type: str, body: bytes, request: Request):
    kind = content_type.split(";")[0].strip().lower()
    # tooth_frame is JSON text, read with the rest of the metadata.
    metadata = {k: v for k, v in request.query_params.items() if k in METADATA_KEYS}
    try:
        if kind == "application/json":
            return parse_json(body)
        if kind in ("text/csv", "application/csv"):
            return parse_csv(body, metadata)
        if kind in _NPZ:
            return parse_npz(body, metadata)
        if kind == "application/x-mcap":
            return parse_mcap(body, {**metadata, **{
                k: v for k, v in request.query_params.items() if k in ROS_OPTIONS}})
    except UploadError as exc:  # every problem found, each naming its field
        raise Problem(422, "Invalid request", str(exc), exc.to_dicts()) from None
    # A body without a type is not taken for JSON: a CSV or npz sent without its
    # header would be refused as broken JSON, naming the wrong thing.
    detail = (f"{kind!r} is not an upload's type" if kind else "missing") + \
        "; send application/json, text/csv, application/x-npz or application/x-mcap"
    raise Problem(415, "Unsupported media type", f"Content-Type: {detail}",
                  [{"field": "Content-Type", "detail": detail}])


@router.post("", status_code=201, response_model=ExtractionOut, openapi_extra=_UPLOAD_BODY)
async def upload_extraction(
    request: Request, session: DbSession, _: Writer,
    idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
):
    body = await request.body()
    # Parsing and storing take tens of milliseconds per recording: off the event loop,
    # so other requests are served meanwhile.
    return await run_in_threadpool(_store, request, session, idempotency_key, body)


def _store(request: Request, session, idempotency_key: str | None, body: bytes):
    content_type = request.headers.get("content-type", "")
    # Only a keyed request is ever compared; hashing a 2 MB body costs milliseconds.
    print_ = idempotency.fingerprint(
        content_type.encode(), str(request.query_params).encode(), body,
    ) if idempotency_key else ""
    answer = idempotency.replay(
        session, idempotency_key, _ROUTE, print_,
        still_there=lambda body: queries.get_extraction(session, body["id"]) is not None)
    if answer is not None:
        return answer
    upload = _parse(content_type, body, request)
    row = queries.add_extraction(session, upload.metadata(), upload.arrays())
    out = ExtractionOut.model_validate(row).model_dump(mode="json")
    return idempotency.respond(session, idempotency_key, _ROUTE, print_, 201, out)


@router.get("", response_model=Page[ExtractionOut])
def list_extractions(
    session: DbSession, caller: Reader, paging: Pagination,
    tooth: Annotated[int | None, Query(ge=11, le=85)] = None,
    group: Literal["incisor", "canine", "premolar", "molar"] | None = None,
    jaw: Literal["upper", "lower"] | None = None,
    operator: Annotated[str | None, Query(max_length=200)] = None,
    level: Literal["expert", "student"] | None = None,
    successful: bool | None = None,
):
    filters = {"tooth": tooth, "group": group, "jaw": jaw, "operator": operator,
               "operator_level": level, "successful": successful}
    rows, total = queries.list_extractions(session, filters, paging.limit, paging.offset,
                                           caller.student_hash)
    return {"items": rows, "total": total}


def _extraction(session, extraction_id: str, caller):
    """The extraction, or a 404: also for a student, one of another student's."""
    return found(queries.get_extraction(session, extraction_id, caller.student_hash),
                 "extraction", extraction_id)


@router.get("/{extraction_id}", response_model=ExtractionOut)
def get_extraction(extraction_id: str, session: DbSession, caller: Reader):
    return _extraction(session, extraction_id, caller)


@router.get(
    "/{extraction_id}/samples", response_model=SamplesOut,
    responses={200: {"content": {"application/x-npz": {}},
                     "description": "JSON columns, or an .npz with ?format=npz"}},
)
def get_samples(extraction_id: str, session: DbSession, caller: Reader,
                format: Literal["json", "npz"] = "json"):
    _extraction(session, extraction_id, caller)
    arrays = queries.extraction_samples(session, extraction_id)
    if format == "npz":
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        return Response(buffer.getvalue(), media_type="application/x-npz")
    return {k: v.tolist() for k, v in arrays.items()}


@router.get("/{extraction_id}/features", response_model=FeaturesOut)
def get_features(extraction_id: str, session: DbSession, caller: Reader,
                 channels: Annotated[str, Query(max_length=200)] = "rx,ry,rz"):
    row = _extraction(session, extraction_id, caller)
    names = [c.strip() for c in channels.split(",") if c.strip()]
    unknown = [c for c in names if c not in CHANNELS]
    if unknown or not names:
        raise field_problem("channels", f"unknown {unknown}; choose from {list(CHANNELS)}")
    arrays = queries.extraction_samples(session, extraction_id)
    values = preprocess(tooth_frame=row.tooth_frame, channels=names, **arrays)
    return {"channels": names, "fs": 100.0, "values": values.tolist()}


@router.delete("/{extraction_id}", status_code=204, response_class=Response)
def delete_extraction(extraction_id: str, session: DbSession, _: Writer):
    if not queries.delete_extraction(session, extraction_id):
        raise not_found("extraction", extraction_id)
    return Response(status_code=204)
