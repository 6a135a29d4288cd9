"""Liveness and readiness."""

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service.api.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    return Health(status="ok")


@router.get("/readyz", response_model=Health,
            responses={503: {"model": Health, "description": "Not ready yet"}})
def readyz(request: Request):
    missing = sorted(name for name, done in request.app.state.readiness.items() if not done)
    if missing:
        return JSONResponse(Health(status="starting", detail=f"waiting for {', '.join(missing)}")
                            .model_dump(), status_code=503)
    return Health(status="ready")
