"""The access log without tokens: ``?access_token=`` (the event stream's, for browsers)
is written as ``access_token=***``. Logs are read by more people than a token should be.
"""

from __future__ import annotations

import logging
import re
from urllib.parse import unquote_plus

#: The logger uvicorn writes one line per request to.
ACCESS_LOGGER = "uvicorn.access"
#: A query parameter: its key, and its value up to the next one (or the line's end).
_PARAMETER = re.compile(r"([?&])([^=&\s\"]*)=([^&\s\"]*)")


def _hidden(match: re.Match) -> str:
    # The key as the service reads it: percent-encoded (access%5Ftoken) is the same key.
    if unquote_plus(match.group(2)).lower() != "access_token":
        return match.group(0)
    return f"{match.group(1)}{match.group(2)}=***"


def hide_tokens(text: str) -> str:
    """``text`` with the value of every ``access_token=`` replaced by ``***``, however its
    key is encoded.

    Examples
    --------
    >>> hide_tokens("GET /v1/sessions/ab/events?access_token=s3cret&x=1")
    'GET /v1/sessions/ab/events?access_token=***&x=1'
    >>> hide_tokens("GET /v1/sessions/ab/events?x=1&access%5Ftoken=s3cret")
    'GET /v1/sessions/ab/events?x=1&access%5Ftoken=***'
    """
    return _PARAMETER.sub(_hidden, text)


class HideTokens(logging.Filter):
    """Rewrites the arguments of a log record (uvicorn passes the path as one)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(hide_tokens(a) if isinstance(a, str) else a
                                for a in record.args)
        elif isinstance(record.msg, str):
            record.msg = hide_tokens(record.msg)
        return True


def install() -> None:
    """Filter the access log; called at start-up, once uvicorn has set its loggers up."""
    logger = logging.getLogger(ACCESS_LOGGER)
    if not any(isinstance(f, HideTokens) for f in logger.filters):
        logger.addFilter(HideTokens())
