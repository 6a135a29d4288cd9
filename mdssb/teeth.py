"""Tooth reference data: FDI codes, groups, jaws, roots and the taught movement.

The recommended movements are the paper's Table I (adapted there from the
standard teaching text). Teeth the table does not list get the movement the
table gives their group, so every valid code has an answer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ._errors import InputError

__all__ = ["GROUPS", "MOVEMENTS", "Tooth", "tooth", "all_teeth", "group_of"]

GROUPS = ("incisor", "canine", "premolar", "molar")

#: Plain-words movement kinds, in the order the analysis reports them.
MOVEMENTS = ("twist", "rock", "rock+twist")

_QUADRANT_NAMES = {
    1: "upper right", 2: "upper left", 3: "lower left", 4: "lower right",
    5: "upper right", 6: "upper left", 7: "lower left", 8: "lower right",
}

# Table I of the paper: main movement and root shape per permanent tooth.
_TABLE_I: dict[int, tuple[str, str, str]] = {}


def _table(codes, movement, direction, roots):
    for code in codes:
        _TABLE_I[code] = (movement, direction, roots)


_table((11, 21), "twist", "about the long axis", "round single root")
_table((34, 35, 44, 45), "twist", "about the long axis", "single root, sometimes two")
_table((12, 22), "rock", "buccal/palatal", "oval single root")
_table((13, 23), "rock+twist", "buccal/palatal", "long oval single root")
_table((15, 25), "rock+twist", "buccal/palatal", "flat root")
_table((31, 32, 33, 41, 42, 43), "rock", "buccal/lingual", "long oval single root")
_table((14, 24), "rock", "buccal/palatal", "two thin roots")
_table((16, 17, 26, 27), "rock", "buccal/palatal", "three roots")
_table((36, 37, 46, 47), "rock", "mostly lingual", "two flat roots")
# The printed table's twisting row reads "24, 25, 44, 45", which would list 24 and 25
# twice (they have rows of their own); the lower premolars 34, 35 complete the pair
# with 44, 45 and are the teeth taught to be rotated, so that is the reading used.

# Movement the table implies for a group when it does not list the tooth itself.
_GROUP_DEFAULT = {
    "incisor": ("rock", "buccal/lingual", "single root"),
    "canine": ("rock+twist", "buccal/lingual", "long single root"),
    "premolar": ("rock+twist", "buccal/lingual", "one or two roots"),
    "molar": ("rock", "buccal/lingual", "two or three roots"),
}


@dataclass(frozen=True)
class Tooth:
    """One tooth in FDI notation.

    Attributes
    ----------
    fdi : int
        Two-digit FDI code (quadrant then position).
    quadrant, position : int
        The two digits.
    permanent : bool
        Quadrants 1-4 are permanent teeth, 5-8 deciduous.
    group : str
        One of :data:`GROUPS`.
    jaw : str
        ``"upper"`` or ``"lower"``.
    side : str
        Quadrant in words, from the patient's point of view.
    name : str
        Clinical name, e.g. ``"upper left central incisor"``.
    roots : str
        Root description.
    movement : str
        Recommended main movement: one of :data:`MOVEMENTS`.
    direction : str
        Direction of that movement in words.
    in_table : bool
        Whether the paper's Table I lists the tooth itself.

    Examples
    --------
    >>> from mdssb.teeth import tooth
    >>> t = tooth(36)
    >>> t.name, t.roots, t.movement, t.direction
    ('lower left first molar', 'two flat roots', 'rock', 'mostly lingual')
    >>> sorted(t.to_dict())[:4]
    ['direction', 'fdi', 'group', 'in_table']
    """

    fdi: int
    quadrant: int
    position: int
    permanent: bool
    group: str
    jaw: str
    side: str
    name: str
    roots: str
    movement: str
    direction: str
    in_table: bool

    def to_dict(self) -> dict:
        return asdict(self)


_PERMANENT_NAMES = {
    1: "central incisor", 2: "lateral incisor", 3: "canine", 4: "first premolar",
    5: "second premolar", 6: "first molar", 7: "second molar", 8: "third molar",
}
_DECIDUOUS_NAMES = {
    1: "central incisor", 2: "lateral incisor", 3: "canine", 4: "first molar",
    5: "second molar",
}


def _parse_code(code) -> tuple[int, int]:
    if isinstance(code, bool):
        raise InputError("tooth", f"{code!r} is not an FDI code")
    if isinstance(code, int | float) and not isinstance(code, bool):
        if isinstance(code, float) and not code.is_integer():
            raise InputError("tooth", f"{code!r} is not an FDI code (two digits, e.g. 11)")
        text = str(int(code))
    elif isinstance(code, str):
        text = code.strip()
    else:
        try:  # numpy integers and the like
            text = str(int(code))
        except (TypeError, ValueError):
            raise InputError("tooth", f"{code!r} is not an FDI code") from None
    if len(text) != 2 or not text.isdigit():
        raise InputError("tooth", f"{code!r} is not an FDI code (two digits, e.g. 11)")
    quadrant, position = int(text[0]), int(text[1])
    if not 1 <= quadrant <= 8:
        raise InputError("tooth", f"{code!r} has quadrant {quadrant}; FDI quadrants are 1-8")
    limit = 8 if quadrant <= 4 else 5
    if not 1 <= position <= limit:
        kind = "permanent" if quadrant <= 4 else "deciduous"
        raise InputError("tooth", f"{code!r} has position {position}; {kind} quadrant "
                         f"{quadrant} holds positions 1-{limit}")
    return quadrant, position


def group_of(quadrant: int, position: int) -> str:
    """Tooth group of a quadrant and position (deciduous 4-5 are molars).

    Examples
    --------
    >>> from mdssb.teeth import group_of
    >>> group_of(1, 3), group_of(2, 5), group_of(5, 4)
    ('canine', 'premolar', 'molar')
    """
    if position <= 2:
        return "incisor"
    if position == 3:
        return "canine"
    if quadrant <= 4 and position <= 5:
        return "premolar"
    return "molar"


def tooth(code) -> Tooth:
    """Reference data of one tooth.

    Parameters
    ----------
    code : int or str
        FDI code such as ``11`` or ``"46"``.

    Raises
    ------
    InputError
        If ``code`` is not a valid FDI code (e.g. ``19``, ``09``, ``91``, ``"ab"``);
        its field is ``"tooth"``.

    Examples
    --------
    >>> from mdssb import InputError
    >>> from mdssb.teeth import tooth
    >>> t = tooth(11)
    >>> t.name, t.group, t.movement, t.direction
    ('upper right central incisor', 'incisor', 'twist', 'about the long axis')
    >>> tooth("46").movement, tooth(55).name
    ('rock', 'upper right deciduous second molar')
    >>> try:
    ...     tooth(19)
    ... except InputError as error:
    ...     print(error.field, "|", error.detail)
    tooth | 19 has position 9; permanent quadrant 1 holds positions 1-8
    """
    quadrant, position = _parse_code(code)
    permanent = quadrant <= 4
    group = group_of(quadrant, position)
    jaw = "upper" if quadrant in (1, 2, 5, 6) else "lower"
    fdi = quadrant * 10 + position
    # A deciduous tooth is taught like its permanent successor's group.
    row = _TABLE_I.get(fdi) if permanent else None
    in_table = row is not None
    movement, direction, roots = row if row else _GROUP_DEFAULT[group]
    if jaw == "upper":
        direction = direction.replace("lingual", "palatal")
    names = _PERMANENT_NAMES if permanent else _DECIDUOUS_NAMES
    name = f"{jaw} {_QUADRANT_NAMES[quadrant].split()[1]} {'' if permanent else 'deciduous '}"
    name += names[position]
    return Tooth(
        fdi=fdi, quadrant=quadrant, position=position, permanent=permanent, group=group,
        jaw=jaw, side=_QUADRANT_NAMES[quadrant], name=name, roots=roots, movement=movement,
        direction=direction, in_table=in_table,
    )


def all_teeth(permanent: bool | None = None) -> list[Tooth]:
    """Every valid tooth, in FDI order; ``permanent`` filters when given.

    Examples
    --------
    >>> from mdssb.teeth import all_teeth
    >>> len(all_teeth()), len(all_teeth(permanent=True)), all_teeth()[0].fdi
    (52, 32, 11)
    """
    out = []
    for quadrant in range(1, 9):
        for position in range(1, (8 if quadrant <= 4 else 5) + 1):
            t = tooth(quadrant * 10 + position)
            if permanent is None or t.permanent == permanent:
                out.append(t)
    return out
