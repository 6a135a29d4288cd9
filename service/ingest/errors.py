"""The error of an upload that cannot be stored."""

from __future__ import annotations

from mdssb import InputError


class UploadError(InputError):
    """An upload that cannot be stored, naming the offending field.

    Parameters
    ----------
    field : str
        What to fix, e.g. ``"samples.position"``, ``"tooth"`` or ``"body"``.
    detail : str
        Why, in words, naming the sample or line when known.
    """


    def to_dict(self) -> dict:
        """The error as one item of a problem+json ``errors`` list."""
        return {"field": self.field, "detail": self.detail}
