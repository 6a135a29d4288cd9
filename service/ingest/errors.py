"""The error of an upload that cannot be stored, and the problems it gathers."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TypeVar

from mdssb import InputError

T = TypeVar("T")


class UploadError(InputError):
    """An upload that cannot be stored, naming every offending field found.

    ``field`` and ``detail`` are the first problem; ``errors`` holds all of them, that
    one first, so that a client fixes an upload in one round. ``str(error)`` joins them
    with ``"; "``.

    Parameters
    ----------
    field : str
        What to fix, e.g. ``"samples.position"``, ``"tooth"`` or ``"body"``.
    detail : str
        Why, in words, naming the sample or line when known.
    more : iterable of (field, detail), optional
        Further problems of the same upload.
    """

    def __init__(self, field: str, detail: str, more: Iterable[tuple[str, str]] = ()):
        super().__init__(field, detail)
        self.errors: list[tuple[str, str]] = [(field, detail), *more]
        if len(self.errors) > 1:
            self.args = ("; ".join(f"{f}: {d}" for f, d in self.errors),)

    @classmethod
    def of(cls, errors: list[tuple[str, str]]) -> UploadError:
        """One error carrying every ``(field, detail)`` of ``errors`` (not empty)."""
        (field, detail), *more = errors
        return cls(field, detail, more)

    def __reduce__(self):
        return type(self), (self.field, self.detail, tuple(self.errors[1:]))

    def to_dict(self) -> dict:
        """The first problem as one item of a problem+json ``errors`` list."""
        return {"field": self.field, "detail": self.detail}

    def to_dicts(self) -> list[dict]:
        """Every problem, as a problem+json ``errors`` list."""
        return [{"field": field, "detail": detail} for field, detail in self.errors]


class Problems:
    """The problems of one upload, gathered from checks that do not depend on each
    other and raised together as one `UploadError`."""

    def __init__(self):
        self.found: list[tuple[str, str]] = []

    def add(self, field: str, detail: str) -> None:
        self.found.append((field, detail))

    def check(self, check: Callable[..., T], *args, **kwargs) -> T | None:
        """``check(*args, **kwargs)``, or None when it raised an `UploadError` (kept)."""
        try:
            return check(*args, **kwargs)
        except UploadError as e:
            self.found.extend(e.errors)
            return None

    def __bool__(self) -> bool:
        return bool(self.found)

    def raise_found(self) -> None:
        """Raise every problem gathered so far, if there is one."""
        if self.found:
            raise UploadError.of(self.found)
