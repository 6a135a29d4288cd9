"""Request and response shapes of the REST API (SPEC 6), separate from the tables."""

from __future__ import annotations

from datetime import datetime
from typing import Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict

T = TypeVar("T")


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int


class ToothOut(BaseModel):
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


class ToothFrame(BaseModel):
    position: list[float]
    quaternion: list[float]


class ExtractionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    tooth: int
    group: str
    jaw: str
    operator: str
    operator_level: Literal["expert", "student"]
    successful: bool
    specimen: str
    notes: str
    tooth_frame: ToothFrame | None
    n_samples: int
    duration_s: float
    created_at: datetime


class SamplesOut(BaseModel):
    t: list[float]
    position: list[list[float]]
    quaternion: list[list[float]]
    force: list[list[float]]
    torque: list[list[float]]


class FeaturesOut(BaseModel):
    channels: list[str]
    fs: float
    values: list[list[float]]


class Health(BaseModel):
    status: str
    detail: str | None = None
