"""Building a primitive library from stored extractions: the job's work, no web code.

Everything algorithmic is a call into `mdssb`; this module only gathers inputs and
shapes the outputs for storage.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from pydantic import BaseModel, ConfigDict, Field, model_validator

from mdssb import CHANNELS, MDSSB, analysis, preprocess_many

DEFAULT_FILTER = {"operator_level": "expert", "successful": True}


class JobParams(BaseModel):
    """MDSSB and preprocessing parameters of a job (SPEC 4), validated at submission."""

    model_config = ConfigDict(extra="forbid")

    l_seg: int = Field(default=100, ge=2, le=10_000)
    m_sim: float | str = Field(default="auto", description='a positive number or "auto"')
    q: float = Field(default=0.5, ge=0.0, le=1.0)
    min_cluster_size: int = Field(default=3, ge=1)
    n_iter: int = Field(default=1, ge=1, le=10)
    channels: list[str] = Field(default_factory=lambda: ["rx", "ry", "rz"], min_length=1)
    cutoff: float = Field(default=1.0, gt=0.0, lt=50.0)
    order: int = Field(default=4, ge=1, le=10)
    savgol_window: int = Field(default=31, ge=1, le=1001)
    savgol_order: int = Field(default=3, ge=0, le=10)
    n_bootstrap: int = Field(default=10, ge=0, le=200)

    @model_validator(mode="after")
    def _check(self):
        if isinstance(self.m_sim, str) and self.m_sim != "auto":
            raise ValueError('m_sim: must be a positive number or "auto"')
        if not isinstance(self.m_sim, str) and not self.m_sim > 0:
            raise ValueError("m_sim: must be positive")
        unknown = [c for c in self.channels if c not in CHANNELS]
        if unknown or len(set(self.channels)) != len(self.channels):
            raise ValueError(f"channels: unknown or repeated {unknown or self.channels}; "
                             f"choose from {list(CHANNELS)}")
        if self.savgol_order >= self.savgol_window:
            raise ValueError("savgol_order: must be below savgol_window")
        return self

    def preprocessing(self) -> dict:
        return {"channels": list(self.channels), "cutoff": self.cutoff, "order": self.order,
                "savgol_window": self.savgol_window, "savgol_order": self.savgol_order}


class JobFilter(BaseModel):
    """Which extractions a job uses; the default is the successful expert extractions."""

    model_config = ConfigDict(extra="forbid")

    operator_level: str | None = "expert"
    successful: bool | None = True
    tooth: int | None = None
    group: str | None = None
    jaw: str | None = None
    operator: str | None = None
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
