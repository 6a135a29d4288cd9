"""Every database query of the service, in one place."""

from __future__ import annotations

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from .ingest import Upload, decode_array, encode_array
from .models import Extraction, ExtractionSamples, IdempotentRequest

EXTRACTION_FILTERS = ("tooth", "group", "jaw", "operator", "operator_level", "successful")


def add_extraction(session: Session, upload: Upload) -> Extraction:
    meta = upload.metadata()
    row = Extraction(
        tooth=meta["tooth"], group=meta["group"], jaw=meta["jaw"], operator=meta["operator"],
        operator_level=meta["operator_level"], successful=meta["successful"],
        specimen=meta["specimen"], notes=meta["notes"], tooth_frame=meta["tooth_frame"],
        n_samples=upload.n_samples, duration_s=upload.duration_s,
    )
    row.samples = ExtractionSamples(
        t=encode_array(upload.t), position=encode_array(upload.position),
        quaternion=encode_array(upload.quaternion), force=encode_array(upload.force),
        torque=encode_array(upload.torque),
    )
    session.add(row)
    session.flush()
    return row


def get_extraction(session: Session, extraction_id: str) -> Extraction | None:
    return session.get(Extraction, extraction_id)


def extraction_samples(session: Session, extraction_id: str) -> dict[str, np.ndarray] | None:
    row = session.get(ExtractionSamples, extraction_id)
    if row is None:
        return None
    return {
        "t": decode_array(row.t, 1), "position": decode_array(row.position, 3),
        "quaternion": decode_array(row.quaternion, 4), "force": decode_array(row.force, 3),
        "torque": decode_array(row.torque, 3),
    }


def list_extractions(session: Session, filters: dict, limit: int, offset: int):
    query = select(Extraction)
    for name in EXTRACTION_FILTERS:
        value = filters.get(name)
        if value is not None:
            query = query.where(getattr(Extraction, name) == value)
    total = session.scalar(select(func.count()).select_from(query.subquery()))
    rows = session.scalars(
        query.order_by(Extraction.created_at, Extraction.id).limit(limit).offset(offset)
    ).all()
    return rows, int(total or 0)


def delete_extraction(session: Session, extraction_id: str) -> bool:
    row = session.get(Extraction, extraction_id)
    if row is None:
        return False
    session.delete(row)
    return True


def find_idempotent(session: Session, key: str, route: str) -> IdempotentRequest | None:
    return session.get(IdempotentRequest, (key, route))


def save_idempotent(session: Session, key: str, route: str, fingerprint: str,
                    status_code: int, body: str) -> None:
    session.add(IdempotentRequest(key=key, route=route, fingerprint=fingerprint,
                                  status_code=status_code, body=body))
