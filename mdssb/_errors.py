"""The library's error for bad input: a `ValueError` that names the field at fault."""

from __future__ import annotations


class InputError(ValueError):
    """An argument the library cannot use, naming it.

    ``str(error)`` reads ``"<field>: <detail>"``; callers that report the field on its
    own (a web form, a problem+json ``errors`` list) read `field` and `detail` instead
    of parsing the text.

    Parameters
    ----------
    field : str
        What to fix: an argument (``"l_seg"``), an array of a recording
        (``"quaternion"``) or an entry of one (``"tooth_frame.position"``).
    detail : str
        Why, in words, naming the sample when known.

    Examples
    --------
    >>> error = InputError("l_seg", "must be an integer >= 2, got 1")
    >>> str(error)
    'l_seg: must be an integer >= 2, got 1'
    >>> error.field, isinstance(error, ValueError)
    ('l_seg', True)
    """

    def __init__(self, field: str, detail: str):
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail

    def __reduce__(self):
        # Pickling re-calls __init__ with the arguments: keep both parts, since errors
        # cross process boundaries in jobs.
        return type(self), (self.field, self.detail)
