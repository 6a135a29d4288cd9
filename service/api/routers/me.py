"""The caller itself: who the bearer token is."""

from fastapi import APIRouter, Request

from service.api.deps import SESSION, STUDENT, TEACHERS, allow
from service.api.errors import ERROR_RESPONSES
from service.api.schemas import Me

router = APIRouter(prefix="/v1/me", tags=["me"])

_identify = allow(*TEACHERS, STUDENT, SESSION, session_tokens=True)


@router.get("", response_model=Me,
            responses={401: {**ERROR_RESPONSES[401], "description": "An unknown token"}})
def get_me(request: Request) -> Me:
    """The caller's role and name, and its session for a session's token.

    Any known token may ask, a live session's included (that of an ended session too):
    the answer is what a client needs to know what the API will let it do. Asked with
    no token at all, the answer is no role (``role`` null) and whether the service asks
    for one: a page opened afresh learns it must sign in without a refusal to show. A
    token the service does not know is still refused (401).
    """
    auth = bool(request.app.state.settings.token_roles)
    if auth and "authorization" not in request.headers:
        return Me(role=None, name=None, session_id=None, auth=True)
    caller = _identify(request)
    return Me(role=caller.role, name=caller.name, session_id=caller.session_id, auth=auth)
