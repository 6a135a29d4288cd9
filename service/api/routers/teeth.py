"""Tooth reference data: FDI codes, groups, roots and the taught movement (Table I)."""


from fastapi import APIRouter

from mdssb import InputError, teeth
from service.api.deps import Pagination, Reader
from service.api.errors import ERROR_RESPONSES, Problem
from service.api.schemas import Page, ToothOut

router = APIRouter(prefix="/v1/teeth", tags=["teeth"], responses=ERROR_RESPONSES)


@router.get("", response_model=Page[ToothOut])
def list_teeth(_: Reader, paging: Pagination, permanent: bool | None = None):
    rows = teeth.all_teeth(permanent)
    page = rows[paging.offset: paging.offset + paging.limit]
    return {"items": [t.to_dict() for t in page], "total": len(rows)}


@router.get("/{fdi}", response_model=ToothOut)
def get_tooth(fdi: str, _: Reader):
    try:
        return teeth.tooth(fdi).to_dict()
    except InputError as exc:
        raise Problem(404, "Not found", str(exc), [{"field": "fdi", "detail": str(exc)}]) from None
