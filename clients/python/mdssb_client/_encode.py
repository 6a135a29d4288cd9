"""Request bodies for recordings: npz when numpy is there, JSON otherwise, and CSV."""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from functools import cache
from typing import Any

ARRAYS = ("t", "position", "quaternion", "force", "torque")
CSV_HEADER = "t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,tx,ty,tz"
NPZ = "application/x-npz"


@cache
def numpy():
    """The numpy module, or None: numpy is optional, and imported only when used."""
    try:
        import numpy as np
    except ImportError:
        return None
    return np


def tooth_frame(frame) -> dict | None:
    """``{"position", "quaternion"}`` from a mapping, a model or a (position, quaternion)
    pair, with plain floats."""
    if frame is None:
        return None
    if isinstance(frame, Mapping):
        position, quaternion = frame["position"], frame["quaternion"]
    elif hasattr(frame, "position") and hasattr(frame, "quaternion"):
        position, quaternion = frame.position, frame.quaternion
    else:
        position, quaternion = frame
    return {"position": plain(position), "quaternion": plain(quaternion)}


def plain(value) -> Any:
    """JSON-ready values: numpy arrays and scalars, tuples and mappings become lists,
    Python numbers and dicts."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def metadata(tooth, operator, operator_level, successful, specimen, notes, frame) -> dict:
    out = {"tooth": tooth, "operator": operator, "operator_level": operator_level,
           "successful": successful, "specimen": specimen, "notes": notes}
    frame = tooth_frame(frame)
    if frame is not None:
        out["tooth_frame"] = frame
    return out


def query(meta: dict) -> dict[str, str]:
    """Metadata as query parameters, the way CSV uploads carry them."""
    out = {}
    for key, value in meta.items():
        if key == "tooth_frame":
            out[key] = json.dumps(value)
        elif isinstance(value, bool):
            out[key] = "true" if value else "false"
        else:
            out[key] = str(value)
    return out


def recording(meta: dict, arrays: dict[str, Any], format: str) -> tuple[bytes, str]:
    """The body and content type of an upload.

    ``format`` is ``"npz"`` (float64 arrays and the metadata in one archive, bit for
    bit), ``"json"`` (the columnar JSON body of ``POST /v1/extractions``; Python writes
    floats so that they read back bit for bit) or ``"auto"`` (npz when numpy can be imported).
    """
    if format == "auto":
        format = "npz" if numpy() is not None else "json"
    if format == "npz":
        return _npz(meta, arrays), NPZ
    if format != "json":
        raise ValueError(f"format must be 'auto', 'npz' or 'json', got {format!r}")
    body = {**meta, "samples": {name: plain(arrays[name]) for name in ARRAYS}}
    try:
        text = json.dumps(body, allow_nan=False, separators=(",", ":"))
    except ValueError:
        raise ValueError("the samples hold NaN or infinity, which JSON cannot carry; "
                         "upload with format='npz' to have the service name the sample"
                         ) from None
    return text.encode(), "application/json"


def _npz(meta: dict, arrays: dict[str, Any]) -> bytes:
    np = numpy()
    if np is None:
        raise ImportError("format='npz' needs numpy: pip install numpy (or use format='json')")
    values = {}
    for name in ARRAYS:
        try:
            values[name] = np.ascontiguousarray(arrays[name], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: not an array of numbers ({exc})") from None
    buffer = io.BytesIO()
    np.savez(buffer, metadata=np.array(json.dumps(meta)), **values)
    return buffer.getvalue()


def samples_from_npz(content: bytes) -> dict:
    np = numpy()
    with np.load(io.BytesIO(content), allow_pickle=False) as archive:
        return {name: archive[name] for name in ARRAYS}
