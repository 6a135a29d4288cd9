"""What a job is asked to do: its MDSSB parameters, a sweep's grid and the filter of its
extractions, validated when the job is submitted. No compute here."""

from __future__ import annotations

from typing import Annotated, Literal

from annotated_types import Interval
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from mdssb import CHANNELS

DEFAULT_FILTER = {"operator_level": "expert", "successful": True}


def _integral(value):
    # JSON Schema counts 165.0 as an integer; strings and booleans are not numbers.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


#: An integer as JSON Schema has it, with strict validation otherwise.
Integer = Annotated[int, BeforeValidator(_integral)]

Channel = Literal["rx", "ry", "rz", "px", "py", "pz", "fx", "fy", "fz", "tx", "ty", "tz"]

#: What the clustering compares of each segment (`mdssb.MDSSB`'s ``representation``).
Representation = Literal["shape", "spectrum", "shape+level", "spectrum+level"]

_REPRESENTATION_HELP = (
    'what the clustering compares of each segment: "shape" (the paper, the default) the '
    'mean-centred window; "spectrum" per channel the magnitude spectrum of that window, '
    'blind to the phase a movement starts at; "shape+level" and "spectrum+level" the same '
    "with the window's per-channel mean (the posture) appended. Primitives, mean curves "
    'and instances stay in the time domain; when to choose which: docs/algorithm.md '
    '"Segment representations"')


class JobParams(BaseModel):
    """MDSSB and preprocessing parameters of a job (docs/api.md), validated at submission."""

    model_config = ConfigDict(extra="forbid", strict=True)

    l_seg: Integer = Field(default=100, ge=2, le=10_000)
    m_sim: Annotated[float, Field(gt=0, allow_inf_nan=False)] | Literal["auto"] = Field(
        default="auto", description='a positive number or "auto"')
    q: float = Field(default=0.5, ge=0.0, le=1.0)
    min_cluster_size: Integer = Field(default=3, ge=1)
    n_iter: Integer = Field(default=1, ge=1, le=10)
    channels: list[Channel] = Field(default_factory=lambda: ["rx", "ry", "rz"], min_length=1,
                                    max_length=len(CHANNELS),
                                    json_schema_extra={"uniqueItems": True})
    cutoff: float = Field(default=1.0, gt=0.0, lt=50.0)
    order: Integer = Field(default=4, ge=1, le=10)
    # Bounds that keep the order below the window whatever is chosen (a window under
    # 0.11 s smooths nothing after the 1 Hz low-pass anyway).
    savgol_window: Integer = Field(default=31, ge=11, le=1001)
    savgol_order: Integer = Field(default=3, ge=0, le=10)
    n_bootstrap: Integer = Field(default=10, ge=0, le=200)
    n_shards: Annotated[int, Field(ge=1, le=1000), BeforeValidator(_integral)] | Literal[
        "auto"] = Field(default="auto", description=(
            'leader-clustering shards: "auto" is the paper\'s single pass below 2,000 '
            "extractions and one shard per 1,000 above (docs/algorithm.md)"))
    representation: Representation = Field(default="shape", description=_REPRESENTATION_HELP)

    @model_validator(mode="after")
    def _check(self):
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"channels: {self.channels} names a channel twice")
        return self

    def preprocessing(self) -> dict:
        return {"channels": list(self.channels), "cutoff": self.cutoff, "order": self.order,
                "savgol_window": self.savgol_window, "savgol_order": self.savgol_order}


#: The axes of a sweep's grid, each a parameter of `JobParams`.
GRID_AXES = ("l_seg", "m_sim", "q", "representation")

#: Most values per axis of a sweep's grid, and most points in all.
MAX_AXIS, MAX_POINTS = 20, 200
_UNIQUE = {"uniqueItems": True}


class SweepGrid(BaseModel):
    """The values a sweep job tries of ``l_seg``, ``m_sim``, ``q`` and ``representation``;
    their product."""

    model_config = ConfigDict(extra="forbid", strict=True)

    l_seg: list[Annotated[int, Field(ge=2, le=10_000), BeforeValidator(_integral)]] = Field(
        default_factory=lambda: [100], min_length=1, max_length=MAX_AXIS, json_schema_extra=_UNIQUE)
    m_sim: list[Annotated[float, Field(gt=0, allow_inf_nan=False)] | Literal["auto"]] = Field(
        default_factory=lambda: ["auto"], min_length=1, max_length=MAX_AXIS,
        json_schema_extra=_UNIQUE)
    q: list[Annotated[float, Field(ge=0.0, le=1.0)]] = Field(
        default_factory=lambda: [0.5], min_length=1, max_length=MAX_AXIS, json_schema_extra=_UNIQUE)
    representation: list[Representation] = Field(
        default_factory=lambda: ["shape"], min_length=1, max_length=MAX_AXIS,
        json_schema_extra=_UNIQUE, description="the representations to try (see "
        "JobParams.representation); rows of the sweep say which each point used")

    @model_validator(mode="after")
    def _check(self):
        for name in GRID_AXES:
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise ValueError(f"{name}: {values} names a value twice")
        points = len(self.l_seg) * len(self.m_sim) * len(self.q) * len(self.representation)
        if points > MAX_POINTS:
            raise ValueError(f"the grid has {points} points; at most {MAX_POINTS}")
        return self


def stored_grid(grid: dict | None) -> dict | None:
    """A stored grid with every axis: one stored before an axis existed gets its default
    (the value such a sweep ran with)."""
    return None if grid is None else SweepGrid.model_validate(grid).model_dump()


class JobFilter(BaseModel):
    """Which extractions a job uses; the default is the successful expert extractions."""

    model_config = ConfigDict(extra="forbid", strict=True)

    operator_level: Literal["expert", "student"] | None = "expert"
    successful: bool | None = True
    tooth: Annotated[int, Interval(ge=11, le=85), BeforeValidator(_integral)] | None = None
    group: Literal["incisor", "canine", "premolar", "molar"] | None = None
    jaw: Literal["upper", "lower"] | None = None
    operator: Annotated[str, Field(max_length=200)] | None = None
    ids: list[str] | None = Field(default=None, max_length=100_000)
