"""Tooth reference data: FDI codes, groups, roots and the taught movement (Table I)."""

from typing import Annotated

from fastapi import APIRouter, Query

from mdssb import teeth
from service.api.deps import Reader
from service.api.errors import ERROR_RESPONSES, Problem
from service.api.schemas import Page, ToothOut

router = APIRouter(prefix="/v1/teeth", tags=["teeth"], responses=ERROR_RESPONSES)


@router.get("", response_model=Page[ToothOut])
def list_teeth(_: Reader, permanent: bool | None = None,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100,
               offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0):
    rows = teeth.all_teeth(permanent)
    return {"items": [t.to_dict() for t in rows[offset: offset + limit]], "total": len(rows)}


@router.get("/{fdi}", response_model=ToothOut)
def get_tooth(fdi: str, _: Reader):
    try:
        return teeth.tooth(fdi).to_dict()
    except ValueError as exc:
        raise Problem(404, "Not found", str(exc), [{"field": "fdi", "detail": str(exc)}]) from None
