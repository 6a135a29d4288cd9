"""Building a primitive library from stored extractions: the job's work, no web code.

Everything algorithmic is a call into `mdssb`; this module only gathers inputs and
shapes the outputs for storage.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Annotated, Literal

from annotated_types import Interval
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from mdssb import CHANNELS, MDSSB, analysis, preprocess_many

DEFAULT_FILTER = {"operator_level": "expert", "successful": True}

def _integral(value):
    # JSON Schema counts 165.0 as an integer; strings and booleans are not numbers.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


#: An integer as JSON Schema has it, with strict validation otherwise.
Integer = Annotated[int, BeforeValidator(_integral)]

Channel = Literal["rx", "ry", "rz", "px", "py", "pz", "fx", "fy", "fz", "tx", "ty", "tz"]


class JobParams(BaseModel):
    """MDSSB and preprocessing parameters of a job (SPEC 4), validated at submission."""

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

    @model_validator(mode="after")
    def _check(self):
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"channels: {self.channels} names a channel twice")
        return self

    def preprocessing(self) -> dict:
        return {"channels": list(self.channels), "cutoff": self.cutoff, "order": self.order,
                "savgol_window": self.savgol_window, "savgol_order": self.savgol_order}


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


def build_library(recordings, params: JobParams,
                  progress: Callable[[float], None] = lambda fraction: None) -> dict:
    """Preprocess, fit and analyse; the fields of a `Library` row.

    Parameters
    ----------
    recordings : list of (id, group, tooth_frame, arrays)
        ``arrays`` holds t, position, quaternion, force, torque; in fit order.
    params : JobParams
    progress : callable
        Called with the fraction done (0..1) as the work goes.
    """
    if not recordings:
        raise ValueError("filter: no extraction matches")
    features = []
    # Chunks keep progress moving and memory bounded; each chunk shares the fixed cost
    # of the rotation operations (see mdssb.preprocess_many).
    chunk = 50
    for lo in range(0, len(recordings), chunk):
        part = [{**arrays, "tooth_frame": frame}
                for _, _, frame, arrays in recordings[lo:lo + chunk]]
        features.extend(preprocess_many(part, **params.preprocessing()))
        progress(0.6 * min(lo + chunk, len(recordings)) / len(recordings))
    model = MDSSB(l_seg=params.l_seg, m_sim=params.m_sim, q=params.q,
                  min_cluster_size=params.min_cluster_size, n_iter=params.n_iter,
                  n_bootstrap=params.n_bootstrap)
    model.fit(features, channels=params.channels, preprocessing=params.preprocessing())
    progress(0.85)
    groups = [group for _, group, _, _ in recordings]
    n = len(model.primitives_)
    result = {
        "params": params.model_dump(),
        "extraction_ids": [ident for ident, _, _, _ in recordings],
        "groups": groups,
        "model": json.dumps(model.to_dict()),
        "prevalence": analysis.prevalence(model.sample_labels_, groups, n),
        "occurrence": analysis.occurrence(model.primitives_, groups),
        "fourier": analysis.fourier_baseline(features, groups, params.channels),
    }
    progress(0.95)
    return result
