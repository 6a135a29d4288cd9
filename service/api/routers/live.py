"""The live bridge itself: where rigs connect, and what it has refused."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field

from service.api.deps import Writer, bridge_of
from service.api.errors import ERROR_RESPONSES

router = APIRouter(prefix="/v1/live", tags=["sessions"], responses=ERROR_RESPONSES)


class LiveOut(BaseModel):
    instance: str = Field(description="this service process's name: the owner recorded "
                                      "with the sessions it labels")
    mode: str
    endpoints: list[str] = Field(description="where rigs connect (Zenoh client mode)")
    active_sessions: int
    stats: dict[str, int] = Field(description="messages and samples taken, and messages "
                                              "refused: unknown or ended session, one "
                                              "another instance labels, unreadable, "
                                              "unsealed; events not sent")
    busy: dict[str, float] = Field(description="seconds spent per stage since start")
    lag_s: float = Field(description="longest wait of a sample message between its arrival "
                                     "and its processing since the last call")
    load: dict[str, float | int | bool] = Field(
        description="what the admission of new sessions reads (docs/live.md, Admission): "
                    "active_sessions and max_sessions, duty (the work thread's busy "
                    "fraction) and lag_s (the longest wait of a message) over the last "
                    "5 s, and full: whether a start would be refused now")
    processes: list[dict[str, str | int | bool | None]] = Field(
        description="the labelling processes this one started (docs/live.md, Labelling "
                    "processes): each one's instance name, pid, the URL of its own API "
                    "on this host, whether it runs and answers, and how often it was "
                    "started again; empty in a labelling process")


@router.get("", response_model=LiveOut)
def live_status(request: Request, _: Writer):
    bridge = bridge_of(request)
    return {"instance": bridge.name, "mode": request.app.state.settings.zenoh_mode,
            "endpoints": bridge.endpoints,
            "active_sessions": bridge.active_count, "stats": dict(bridge.stats),
            "busy": {k: round(v, 3) for k, v in bridge.busy.items()},
            "lag_s": round(bridge.take_lag(), 4), "load": bridge.load,
            "processes": labellers.state() if (labellers := request.app.state.labellers)
            else []}
