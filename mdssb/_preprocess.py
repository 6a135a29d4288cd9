"""Preprocessing of raw recordings into MDSSB features (docs/algorithm.md, Preprocessing).

Each step is its own function so a researcher can inspect or replace it; `preprocess`
chains them in the order the study used.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.ndimage import correlate1d
from scipy.signal import butter, savgol_coeffs, sosfiltfilt
from scipy.spatial.transform import Rotation

from ._errors import InputError

__all__ = [
    "CHANNELS",
    "DEFAULT_CHANNELS",
    "SAMPLE_ARRAYS",
    "Recording",
    "validate_recording",
    "to_tooth_frame",
    "continuous_quaternions",
    "resample_uniform",
    "slerp",
    "rotation_features",
    "feature_matrix",
    "lowpass",
    "smooth",
    "preprocess",
    "features_of",
    "preprocess_many",
    "CHANNEL_LABELS",
]

#: Every channel `preprocess` can produce: rotation vector, position, force, torque.
CHANNELS = ("rx", "ry", "rz", "px", "py", "pz", "fx", "fy", "fz", "tx", "ty", "tz")
#: The study's channels: rotation since the first sample, in the tooth frame's axes.
DEFAULT_CHANNELS = ("rx", "ry", "rz")
#: What each channel means anatomically, for people (code keeps the channel names). The
#: tooth frame: z the long axis, out of the socket; x mesio-distal, a positive rotation
#: about it tipping the crown buccally; y bucco-lingual, completing the frame.
CHANNEL_LABELS = {
    "rx": "rocking bucco-lingually (about the mesio-distal axis)",
    "ry": "rocking mesio-distally (about the bucco-lingual axis)",
    "rz": "twisting (about the long axis)",
    "px": "moving mesio-distally",
    "py": "moving bucco-lingually",
    "pz": "moving along the long axis",
    "fx": "force, mesio-distal",
    "fy": "force, bucco-lingual",
    "fz": "force along the long axis",
    "tx": "torque about the mesio-distal axis",
    "ty": "torque about the bucco-lingual axis",
    "tz": "torque about the long axis",
}
#: The arrays of a raw recording and the values in each of their rows: seconds, metres,
#: a unit quaternion (w, x, y, z), newtons and newton metres.
SAMPLE_ARRAYS = {"t": 1, "position": 3, "quaternion": 4, "force": 3, "torque": 3}

# Below half a unit the "quaternion" is more likely a dropped or garbled reading than a
# rotation that merely lost precision, so normalising it would invent an orientation.
_MIN_QUATERNION_NORM = 0.5
# A 100 Hz rig never leaves half a second between samples on average; a median step
# that large almost always means the clock was sent in milliseconds.
_MAX_MEDIAN_STEP_S = 0.5
_UNIT_CHECK_SAMPLES = 100


def _rotations(quaternion) -> Rotation:
    """Rotations of a (T, 4) ``w, x, y, z`` array, held as a (T, 1) stack.

    scipy 1.17 composes and converts an N-D stack several times faster than the same
    rotations as a flat (T,) stack, and rotation maths dominates preprocessing time.
    """
    return Rotation.from_quat(np.asarray(quaternion)[:, None, :], scalar_first=True)


def _quaternions(rotations: Rotation) -> np.ndarray:
    return rotations.as_quat(scalar_first=True)[:, 0]


def _one(quaternion) -> Rotation:
    return Rotation.from_quat(np.asarray(quaternion, dtype=np.float64)[None, None])


def slerp(t, quaternion, at) -> np.ndarray:
    """Spherical linear interpolation of orientations sampled at ``t``, evaluated at ``at``.

    The same construction as ``scipy.spatial.transform.Slerp`` (each interval's relative
    rotation scaled along its rotation vector), on N-D rotation stacks for speed;
    ``at`` must lie within ``[t[0], t[-1]]``.

    Examples
    --------
    Halfway between no turn and a quarter turn about z is an eighth of a turn:

    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> from mdssb._preprocess import slerp
    >>> q = Rotation.from_rotvec([[0, 0, 0], [0, 0, np.pi / 2]]).as_quat(scalar_first=True)
    >>> half = Rotation.from_quat(slerp([0.0, 1.0], q, [0.5]), scalar_first=True)
    >>> round(float(half.magnitude()[0]), 6) == round(np.pi / 4, 6)
    True
    """
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(quaternion, dtype=np.float64)
    if len(t) == 1:
        return np.repeat(q[:1], len(at), axis=0)
    return _slerp(q, *_intervals(t, np.asarray(at, dtype=np.float64)))


def _intervals(t: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval ``i`` holding each time of ``at`` and the fraction ``alpha`` into it."""
    i = np.clip(np.searchsorted(t, at, side="right") - 1, 0, len(t) - 2)
    return i, (at - t[i]) / (t[i + 1] - t[i])


def _slerp(q: np.ndarray, i: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    rotations = _rotations(q)
    steps = (rotations[:-1].inv() * rotations[1:]).as_rotvec()
    return _quaternions(rotations[i] * Rotation.from_rotvec(steps[i] * alpha[:, None, None]))


@dataclass(frozen=True)
class Recording:
    """A validated recording: float64 arrays, one row per sample.

    ``force`` and ``torque`` are ``None`` when the recording has no wrench.

    Examples
    --------
    >>> from mdssb import validate_recording
    >>> rec = validate_recording([0.0, 0.01], [[0, 0, 0]] * 2, [[2, 0, 0, 0]] * 2)
    >>> len(rec), rec.quaternion[0].tolist(), rec.force is None
    (2, [1.0, 0.0, 0.0, 0.0], True)
    """

    t: np.ndarray
    position: np.ndarray | None  # None only inside preprocessing, for unused channels
    quaternion: np.ndarray
    force: np.ndarray | None = None
    torque: np.ndarray | None = None
    #: Set when the orientations are still in the sensor frame but everything else is
    #: in the tooth frame: the tooth frame's quaternion (see `to_tooth_frame`).
    orientation_frame: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t)


def _as_rows(name: str, value, n: int) -> np.ndarray:
    width = SAMPLE_ARRAYS[name]
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(name, f"must be numbers, shape ({n}, {width})") from None
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(name, f"expected shape ({n}, {width}), got {arr.shape}")
    if arr.shape[0] != n:
        raise InputError(name, f"has {arr.shape[0]} rows but t has {n} samples")
    if not np.isfinite(arr).all():
        i = int(np.argmax(~np.isfinite(arr).all(axis=1)))
        raise InputError(name, f"sample {i} is not finite ({arr[i].tolist()})")
    return arr


def validate_recording(t, position, quaternion, force=None, torque=None) -> Recording:
    """Check a raw recording and return it as float64 arrays.

    Parameters
    ----------
    t : array_like, shape (T,)
        Time in seconds, strictly increasing.
    position : array_like, shape (T, 3)
        Forceps position in metres.
    quaternion : array_like, shape (T, 4)
        Forceps orientation as ``w, x, y, z``; normalised here.
    force, torque : array_like, shape (T, 3), optional
        Wrench on the jaw (N and N m).

    Raises
    ------
    InputError
        Its ``field`` names the array at fault (``"t"``, ``"position"``,
        ``"quaternion"``, ``"force"`` or ``"torque"``), its ``detail`` the first
        offending sample: empty recording, wrong shape or length, non-finite value, time
        not strictly increasing or apparently in milliseconds, quaternion with a norm
        below 0.5.

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb import InputError, validate_recording
    >>> t = np.arange(5) / 100
    >>> rec = validate_recording(t, np.zeros((5, 3)), [[1, 0, 0, 0]] * 5)
    >>> rec.position.shape, rec.quaternion.shape
    ((5, 3), (5, 4))

    The error names the array at fault in ``field``, so a caller need not parse the text:

    >>> try:
    ...     validate_recording(t, np.zeros((4, 3)), [[1, 0, 0, 0]] * 5)
    ... except InputError as error:
    ...     print(error.field, "|", error.detail)
    position | has 4 rows but t has 5 samples
    """
    try:
        t = np.asarray(t, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("t", "must be numbers (seconds)") from None
    if t.ndim != 1:
        raise InputError("t", f"expected a 1-D array of seconds, got shape {t.shape}")
    n = len(t)
    if n == 0:
        raise InputError("t", "the recording has no samples")
    if not np.isfinite(t).all():
        raise InputError("t", f"sample {int(np.argmax(~np.isfinite(t)))} is not finite")
    steps = np.diff(t)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        raise InputError("t", f"must be strictly increasing; t[{i}]={float(t[i])!r} follows "
                              f"t[{i - 1}]={float(t[i - 1])!r}")
    # A median needs enough steps to mean anything; a short batch from a live rig may
    # legitimately straddle a pause. It is sought only when some step is that large:
    # the median is most of the cost of checking a live session's window of samples.
    if (n >= _UNIT_CHECK_SAMPLES and steps.max() > _MAX_MEDIAN_STEP_S
            and np.median(steps) > _MAX_MEDIAN_STEP_S):
        raise InputError(
            "t", f"median step is {np.median(steps):g} s; t must be in seconds (milliseconds?)"
        )
    position = _as_rows("position", position, n)
    quaternion = _as_rows("quaternion", quaternion, n)
    norms = np.sqrt(np.einsum("ij,ij->i", quaternion, quaternion))
    # An overflowing norm (components near 1e200) would normalise to zero, not a rotation.
    unusable = (norms < _MIN_QUATERNION_NORM) | ~np.isfinite(norms)
    if unusable.any():
        i = int(np.argmax(unusable))
        raise InputError(
            "quaternion", f"sample {i} has norm {norms[i]:.3g}; a rotation needs a unit "
            "quaternion (w, x, y, z)"
        )
    quaternion = quaternion / norms[:, None]
    force = None if force is None else _as_rows("force", force, n)
    torque = None if torque is None else _as_rows("torque", torque, n)
    return Recording(t, position, quaternion, force, torque)


class _ToothFrame(NamedTuple):
    """A checked tooth frame: its origin and orientation in the sensor frame."""

    origin: np.ndarray
    rotation: Rotation
    #: The rotation's unit quaternion, w first.
    quaternion: np.ndarray


def _frame(tooth_frame) -> _ToothFrame:
    """Check and read a tooth frame; an already read one is returned as it is, so a
    caller labelling window after window reads its frame once."""
    if isinstance(tooth_frame, _ToothFrame):
        return tooth_frame
    try:
        origin = np.asarray(tooth_frame["position"], dtype=np.float64)
        q = np.asarray(tooth_frame["quaternion"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise InputError(
            "tooth_frame", "expected {'position': [x, y, z], 'quaternion': [w, x, y, z]}"
        ) from None
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise InputError("tooth_frame.position", "expected 3 finite numbers")
    if q.shape != (4,) or not np.isfinite(q).all():
        raise InputError("tooth_frame.quaternion", "expected 4 finite numbers (w, x, y, z)")
    if np.linalg.norm(q) < _MIN_QUATERNION_NORM:
        raise InputError("tooth_frame.quaternion", "norm below 0.5, not a rotation")
    rotation = Rotation.from_quat(q, scalar_first=True)
    return _ToothFrame(origin, rotation, rotation.as_quat(scalar_first=True))


def to_tooth_frame(recording: Recording, tooth_frame, orientation: bool = True) -> Recording:
    """Express a recording in the tooth's local frame (z along the long axis).

    Parameters
    ----------
    recording : Recording
        Samples in the sensor frame.
    tooth_frame : mapping
        The tooth's pose in the sensor frame: ``{"position": [3], "quaternion": [4]}``.
    orientation : bool
        Also compose every orientation with the frame. `preprocess` passes False: the
        rotation since time zero only needs the frame's axes, ``rotvec(F^-1 M F) =
        F^-1 rotvec(M)``, so rotating three numbers per sample later gives the same
        features for a fraction of the cost. The frame is then kept in
        ``orientation_frame``.

    Returns
    -------
    Recording
        Pose relative to the tooth; force in tooth axes; torque about the tooth's origin
        in tooth axes (the sensor measures it about its own origin).

    Examples
    --------
    A forceps held at the tooth's origin, in the tooth's orientation, has the identity
    pose in the tooth frame:

    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> from mdssb import to_tooth_frame, validate_recording
    >>> pose = Rotation.from_euler("xz", [30, 60], degrees=True).as_quat(scalar_first=True)
    >>> frame = {"position": [0.01, 0.02, 0.1], "quaternion": pose}
    >>> rec = validate_recording([0.0], [frame["position"]], [pose])
    >>> local = to_tooth_frame(rec, frame)
    >>> bool(np.allclose(local.position, 0)), bool(np.allclose(abs(local.quaternion), [1, 0, 0, 0]))
    (True, True)
    """
    origin, frame, frame_quaternion = _frame(tooth_frame)
    if not orientation and all(v is None for v in (recording.position, recording.force,
                                                   recording.torque)):
        # Nothing to rotate now (orientations only, as a live window's): no inverse.
        return replace(recording, orientation_frame=frame_quaternion)
    inverse = frame.inv()
    force = torque = None
    if recording.force is not None:
        force = inverse.apply(recording.force)
    if recording.torque is not None:
        torque = recording.torque
        if recording.force is not None:
            # Moving the reference point from the sensor origin to the tooth origin.
            torque = torque - np.cross(origin, recording.force)
        torque = inverse.apply(torque)
    if orientation:
        quaternion = _quaternions(_one(inverse.as_quat()) * _rotations(recording.quaternion))
        pending = None
    else:
        quaternion, pending = recording.quaternion, frame_quaternion
    position = None if recording.position is None else inverse.apply(recording.position - origin)
    return replace(
        recording,
        position=position,
        quaternion=quaternion,
        force=force,
        torque=torque,
        orientation_frame=pending,
    )


def continuous_quaternions(quaternion) -> np.ndarray:
    """Flip quaternion signs so consecutive samples lie in the same hemisphere.

    ``q`` and ``-q`` are the same rotation; rigs switch between them freely, which
    would show as jumps in any component-wise processing.

    Examples
    --------
    >>> from mdssb import continuous_quaternions
    >>> q = [[0.5, 0.5, 0.5, 0.5], [-0.5, -0.5, -0.5, -0.5], [0.5, 0.5, 0.5, 0.5]]
    >>> continuous_quaternions(q).tolist()
    [[0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5, 0.5]]
    """
    q = np.array(quaternion, dtype=np.float64)
    if len(q) < 2:
        return q
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    signs = np.cumprod(np.where(dots < 0, -1.0, 1.0))
    q[1:] *= signs[:, None]
    return q


def _grid(t: np.ndarray, fs: float, start: float | None) -> tuple[np.ndarray, int]:
    origin = t[0] if start is None else start
    # A tolerance of a millionth of a step keeps samples that sit exactly on the grid
    # from being lost to floating-point rounding.
    first = int(np.ceil((t[0] - origin) * fs - 1e-6))
    last = int(np.floor((t[-1] - origin) * fs + 1e-6))
    index = np.arange(first, max(last, first - 1) + 1)
    return origin + index / fs, first


def resample_uniform(
    recording: Recording, fs: float = 100.0, start: float | None = None
) -> tuple[Recording, int]:
    """Resample onto a uniform grid: linear for vectors, slerp for orientation.

    Parameters
    ----------
    recording : Recording
        Validated samples (strictly increasing ``t``).
    fs : float
        Grid rate in Hz.
    start : float, optional
        Time of grid index 0; default the first sample. A live session passes its
        first sample's time so every chunk lands on the same grid.

    Returns
    -------
    Recording
        The resampled recording.
    first : int
        Grid index of its first sample (0 unless ``start`` lies before the recording).

    Examples
    --------
    >>> from mdssb import resample_uniform, validate_recording
    >>> t = [0.0, 0.013, 0.031]
    >>> rec = validate_recording(t, [[x, 0, 0] for x in t], [[1, 0, 0, 0]] * 3)
    >>> grid, first = resample_uniform(rec, fs=100.0)
    >>> grid.t.round(6).tolist(), grid.position[:, 0].round(6).tolist(), first
    ([0.0, 0.01, 0.02, 0.03], [0.0, 0.01, 0.02, 0.03], 0)
    """
    if fs <= 0:
        raise InputError("fs", f"must be positive, got {fs!r}")
    grid, first = _grid(recording.t, fs, start)
    t = recording.t
    if len(t) == 1:
        return replace(recording, t=grid), first
    # Clipping absorbs the sub-microsecond overshoot the grid tolerance allows.
    i, alpha = _intervals(t, np.clip(grid, t[0], t[-1]))
    position, force, torque = _interpolate_vectors(recording, i, alpha)
    quaternion = continuous_quaternions(_slerp(recording.quaternion, i, alpha))
    return Recording(grid, position, quaternion, force, torque,
                     recording.orientation_frame), first


def _interpolate_vectors(recording: Recording, i: np.ndarray, alpha: np.ndarray):
    """Position, force and torque linearly interpolated at the intervals ``i, alpha``."""
    # All vector channels in one gather: one pass instead of one np.interp per column.
    fields = (recording.position, recording.force, recording.torque)
    present = [v for v in fields if v is not None]
    if not present:
        return None, None, None
    stacked = np.hstack(present)
    stacked = stacked[i] + alpha[:, None] * (stacked[i + 1] - stacked[i])
    parts = iter(np.hsplit(stacked, len(present)))
    return tuple(None if v is None else next(parts) for v in fields)


_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _rotation_features_on_grid(parts) -> list[np.ndarray]:
    """`rotation_features` of slerp-resampled orientations, in few rotation operations.

    With ``M_k = R_k R_ref^-1`` and the interval's step ``u_k = rotvec(M_{k+1} M_k^-1)``,
    the slerp ``R_k exp(a s_k)`` (``s_k`` the step in the body frame) satisfies
    ``R_k exp(a s_k) R_ref^-1 = exp(a u_k) M_k``, so the features come straight from the
    raw orientations: seven rotation operations per sample instead of ten. Every
    recording of ``parts`` goes through the same few operations at once, because each
    scipy rotation operation also has a fixed cost that would otherwise be paid per
    recording.

    Parameters
    ----------
    parts : list of (quaternion, i, alpha, reference, frame)
        Per recording: raw orientations (T, 4), the grid's intervals and fractions, the
        time-zero orientation (None: the first sample) and the tooth frame's quaternion
        to express the result in (None: the quaternions' own frame).
    """
    quaternions = [np.asarray(q, dtype=np.float64) for q, *_ in parts]
    lengths = np.array([len(q) for q in quaternions])
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    references = np.stack([q[0] if ref is None else np.asarray(ref, dtype=np.float64)
                           for q, (_, _, _, ref, _) in zip(quaternions, parts, strict=True)])
    if len(parts) == 1:  # one reference: broadcast it, cheaper than repeating it
        reference = Rotation.from_quat(references[:1, None], scalar_first=True)
    else:
        reference = _rotations(np.repeat(references, lengths, axis=0))
    relative = _rotations(np.concatenate(quaternions)) * reference.inv()
    i = np.concatenate([part[1] + offset for part, offset in zip(parts, offsets, strict=True)])
    alpha = np.concatenate([part[2] for part in parts])
    if len(relative) > 1:
        # Steps across two recordings' boundary are computed but never used: a
        # recording's intervals stay inside it, and a one-sample recording has alpha 0.
        steps = (relative[1:] * relative[:-1].inv()).as_rotvec()
        steps = np.concatenate([steps, np.zeros((1, 1, 3))])
        moved = Rotation.from_rotvec(steps[i] * alpha[:, None, None]) * relative[i]
    else:
        moved = relative[i]
    vectors = moved.as_rotvec()[:, 0]
    grid_lengths = [len(p[1]) for p in parts]
    frames = [p[4] for p in parts]
    if any(frame is not None for frame in frames):
        # Every recording's frame in one operation, each grid row with its recording's
        # (the identity for none).
        quaternions = np.stack([_IDENTITY if f is None else np.asarray(f, dtype=np.float64)
                                for f in frames])
        axes = Rotation.from_quat(np.repeat(quaternions, grid_lengths, axis=0)[:, None],
                                  scalar_first=True)
        vectors = axes.inv().apply(vectors[:, None])[:, 0]
    return np.split(vectors, np.cumsum(grid_lengths)[:-1])


def rotation_features(quaternion, reference=None, frame=None) -> np.ndarray:
    """Rotation since the reference, ``R(t) R(0)^T``, as a rotation vector (rad).

    In tooth-frame quaternions (or with the tooth ``frame`` given) the vector's axes are
    the tooth's, so a twist about the long axis shows in ``rz``.

    Parameters
    ----------
    quaternion : array_like, shape (T, 4)
        Orientation, ``w, x, y, z``.
    reference : array_like, shape (4,), optional
        Orientation at time zero, in the same frame as ``quaternion``; default the first
        sample.
    frame : array_like, shape (4,), optional
        Quaternion of the frame whose axes the result is expressed in, when
        ``quaternion`` is not yet in it.

    Examples
    --------
    Two samples turned 0.1 and 0.3 rad about z: the second has turned 0.2 rad since
    the first.

    >>> from scipy.spatial.transform import Rotation
    >>> from mdssb import rotation_features
    >>> q = Rotation.from_rotvec([[0, 0, 0.1], [0, 0, 0.3]]).as_quat(scalar_first=True)
    >>> x = rotation_features(q)
    >>> x.shape, round(float(x[1, 2]), 6)
    ((2, 3), 0.2)
    """
    q = np.asarray(quaternion, dtype=np.float64)
    ref = q[0] if reference is None else np.asarray(reference, dtype=np.float64)
    inverse = Rotation.from_quat(ref[None, None], scalar_first=True).inv()
    vectors = (_rotations(q) * inverse).as_rotvec()[:, 0]
    if frame is None:
        return vectors
    return Rotation.from_quat(np.asarray(frame, dtype=np.float64), scalar_first=True).inv().apply(
        vectors
    )


def feature_matrix(recording: Recording, channels=DEFAULT_CHANNELS, reference=None) -> np.ndarray:
    """Stack the selected channels of a (resampled, tooth-frame) recording.

    ``reference`` is the time-zero orientation (see `rotation_features`).

    Raises
    ------
    InputError
        For an unknown channel, or a force/torque channel when the recording has none
        (field ``"channels"``).

    Examples
    --------
    >>> from mdssb import InputError, feature_matrix, validate_recording
    >>> rec = validate_recording([0.0, 0.01], [[0, 0, 0], [0.001, 0, 0.002]],
    ...                          [[1, 0, 0, 0]] * 2, force=[[0, 0, 5.0]] * 2)
    >>> feature_matrix(rec, ["px", "pz", "fz"]).tolist()
    [[0.0, 0.0, 5.0], [0.001, 0.002, 5.0]]
    >>> try:
    ...     feature_matrix(rec, ["tz"])
    ... except InputError as error:
    ...     print(error)
    channels: 'tz' needs torque samples, which are missing
    """
    channels = _check_channels(channels)
    rotation = None
    if any(c[0] == "r" for c in channels):
        rotation = rotation_features(recording.quaternion, reference, recording.orientation_frame)
    return _stack_channels(channels, rotation, recording.position, recording.force,
                           recording.torque)


def _stack_channels(channels, rotation, position, force, torque) -> np.ndarray:
    blocks = {"r": rotation, "p": position, "f": force, "t": torque}
    columns = []
    for c in channels:
        block = blocks[c[0]]
        if block is None:
            field = "force" if c[0] == "f" else "torque"
            raise InputError("channels", f"{c!r} needs {field} samples, which are missing")
        columns.append(block[:, "xyz".index(c[1])])
    return np.column_stack(columns)


def _check_channels(channels) -> tuple[str, ...]:
    if isinstance(channels, str):
        channels = (channels,)
    channels = tuple(channels)
    if not channels:
        raise InputError("channels", "select at least one channel")
    unknown = [c for c in channels if c not in CHANNELS]
    if unknown:
        raise InputError("channels", f"unknown {unknown}; choose from {list(CHANNELS)}")
    if len(set(channels)) != len(channels):
        raise InputError("channels", f"{list(channels)} names a channel twice")
    return channels


def lowpass(x, cutoff: float = 1.0, fs: float = 100.0, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 (forward-backward, second-order sections).

    Signals too short for the filter's padding get the longest padding they allow; a
    single sample is returned unchanged.

    Examples
    --------
    A slow movement under fast tremor: the 1 Hz low-pass keeps the movement.

    >>> import numpy as np
    >>> from mdssb import lowpass
    >>> t = np.arange(1000) / 100
    >>> slow, tremor = np.sin(2 * np.pi * 0.2 * t), 0.5 * np.sin(2 * np.pi * 10 * t)
    >>> y = lowpass((slow + tremor)[:, None], cutoff=1.0, fs=100.0)
    >>> y.shape, bool(np.abs(y[100:-100, 0] - slow[100:-100]).max() < 0.01)
    ((1000, 1), True)
    """
    x = np.asarray(x, dtype=np.float64)
    if not 0 < cutoff < fs / 2:
        raise InputError("cutoff", f"must lie in (0, {fs / 2:g}) Hz for fs={fs:g}, got {cutoff!r}")
    if int(order) != order or order < 1:
        raise InputError("order", f"must be a positive integer, got {order!r}")
    if len(x) < 2:
        return x.copy()
    sos = _butter(int(order), float(cutoff), float(fs)).copy()
    default_pad = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))
    # Filtering along contiguous rows is several times faster than along axis 0.
    out = sosfiltfilt(sos, np.ascontiguousarray(x.T), axis=-1,
                      padlen=min(default_pad, len(x) - 1))
    return np.ascontiguousarray(out.T)


@lru_cache(maxsize=32)
def _butter(order: int, cutoff: float, fs: float) -> np.ndarray:
    return butter(order, cutoff, fs=fs, output="sos")


def smooth(x, window: int = 31, polyorder: int = 3) -> np.ndarray:
    """Savitzky-Golay smoothing along axis 0.

    The window shrinks to the signal's length (kept odd) when the signal is shorter;
    a signal too short for the polynomial is returned unchanged.

    Examples
    --------
    A cubic polynomial passes through the order-3 smoothing unchanged:

    >>> import numpy as np
    >>> from mdssb import smooth
    >>> x = (np.arange(50.0) ** 3)[:, None]
    >>> bool(np.allclose(smooth(x, window=11, polyorder=3), x))
    True
    """
    x = np.asarray(x, dtype=np.float64)
    if int(window) != window or window < 1:
        raise InputError("savgol_window", f"must be a positive integer, got {window!r}")
    if int(polyorder) != polyorder or polyorder < 0 or polyorder >= window:
        raise InputError(
            "savgol_order", f"must be a non-negative integer below the window ({window}), "
            f"got {polyorder!r}"
        )
    window = min(int(window), len(x) if len(x) % 2 else len(x) - 1)
    if window <= polyorder:
        return x.copy()
    centre, edges = _savgol_plan(window, int(polyorder))
    # Equal to savgol_filter(x, window, polyorder, axis=0, mode="interp"), with the edge
    # fits precomputed: a live labeller smooths a short chunk every second, and refitting
    # the edge polynomials each time costs more than the smoothing itself.
    rows = np.ascontiguousarray(x.T)
    out = correlate1d(rows, centre, axis=-1, mode="constant")
    half = window // 2
    out[:, :half] = rows[:, :window] @ edges.T
    out[:, -half:] = (rows[:, -window:][:, ::-1] @ edges.T)[:, ::-1]
    return np.ascontiguousarray(out.T)


@lru_cache(maxsize=32)
def _savgol_plan(window: int, polyorder: int) -> tuple[np.ndarray, np.ndarray]:
    half = window // 2
    centre = savgol_coeffs(window, polyorder, use="dot")
    # Row k: the value at position k of a polynomial fitted to the first `window` samples.
    edges = np.stack([savgol_coeffs(window, polyorder, pos=k, use="dot") for k in range(half)])
    return centre, edges


def preprocess(
    t,
    position=None,
    quaternion=None,
    force=None,
    torque=None,
    *,
    tooth_frame=None,
    channels=DEFAULT_CHANNELS,
    fs: float = 100.0,
    cutoff: float = 1.0,
    order: int = 4,
    savgol_window: int = 31,
    savgol_order: int = 3,
    start: float | None = None,
    reference=None,
) -> np.ndarray:
    """Turn one raw recording into MDSSB features on a uniform grid.

    Validate, move into the tooth frame, make quaternion signs continuous, resample to
    ``fs``, compute the selected channels, low-pass (zero-phase Butterworth) and smooth
    (Savitzky-Golay).

    Parameters
    ----------
    t : array_like or object
        Time in seconds, shape (T,). An object with ``t``, ``position``, ``quaternion``
        (and optionally ``force``, ``torque``, ``tooth_frame``) attributes or keys, such
        as a :class:`mdssb.synthetic.Extraction`, may be passed alone instead.
    position, quaternion, force, torque : array_like
        See :func:`validate_recording`.
    tooth_frame : mapping, optional
        The tooth's pose in the sensor frame; without it the sensor frame is used.
    channels : sequence of str
        Channels to return, from :data:`CHANNELS`; default the rotation vector.
    fs : float
        Output rate in Hz.
    cutoff, order : float, int
        Butterworth low-pass cutoff (Hz) and order.
    savgol_window, savgol_order : int
        Savitzky-Golay window (samples) and polynomial order.
    start, reference : optional
        Grid origin (s) and time-zero orientation (``w, x, y, z``, in the frame of
        ``quaternion``); a live labeller passes its session's so chunks match the whole
        recording.

    Returns
    -------
    ndarray, shape (T', D)
        One row per grid sample, one column per channel.

    Examples
    --------
    >>> from mdssb import preprocess, synthetic
    >>> e = synthetic.extraction(11, seed=0, duration_s=10)
    >>> x = preprocess(e)  # the recording's own tooth frame is applied
    >>> x.shape
    (1000, 3)

    An incisor is twisted about its long axis, which shows in ``rz``:

    >>> ["rx", "ry", "rz"][int(abs(x).max(axis=0).argmax())]
    'rz'
    >>> preprocess(e.t, e.position, e.quaternion, e.force, tooth_frame=e.tooth_frame,
    ...            channels=["rz", "fz"]).shape
    (1000, 2)
    """
    if position is None and quaternion is None:
        t, position, quaternion, force, torque, frame = _unpack(t)
        tooth_frame = frame if tooth_frame is None else tooth_frame
    recording = validate_recording(t, position, quaternion, force, torque)
    return features_of(recording, tooth_frame=tooth_frame, channels=channels, fs=fs,
                       cutoff=cutoff, order=order, savgol_window=savgol_window,
                       savgol_order=savgol_order, start=start, reference=reference)


def features_of(
    recording: Recording, *, tooth_frame=None, start: float | None = None, reference=None,
    **settings,
) -> np.ndarray:
    """`preprocess` of an already validated recording (see there for the parameters).

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb import preprocess, synthetic, validate_recording
    >>> from mdssb._preprocess import features_of
    >>> e = synthetic.extraction(16, seed=0, duration_s=10)
    >>> rec = validate_recording(e.t, e.position, e.quaternion)
    >>> x = features_of(rec, tooth_frame=e.tooth_frame)
    >>> bool(np.allclose(x, preprocess(e)))
    True
    """
    return _features([recording], [tooth_frame], [start], [reference], **settings)[0]


def preprocess_many(recordings, *, channels=DEFAULT_CHANNELS, fs: float = 100.0,
                    cutoff: float = 1.0, order: int = 4, savgol_window: int = 31,
                    savgol_order: int = 3) -> list[np.ndarray]:
    """`preprocess` every recording of a library, faster than one at a time.

    Parameters
    ----------
    recordings : sequence of objects or mappings
        Each with ``t``, ``position``, ``quaternion`` (and optionally ``force``,
        ``torque``, ``tooth_frame``), as `preprocess` accepts alone.
    channels, fs, cutoff, order, savgol_window, savgol_order
        As for `preprocess`, the same for every recording.

    Returns
    -------
    list of ndarray
        ``preprocess(r)`` of each recording, in order.

    Raises
    ------
    InputError
        For a recording `validate_recording` refuses: ``field`` names its index
        (``"recordings[3]"``) and ``detail`` is that check's own message
        (``"position: sample 0 is not finite ([nan, 0.0, 0.0])"``).

    Examples
    --------
    >>> from mdssb import InputError, preprocess_many, synthetic
    >>> library = synthetic.library(3, seed=0)
    >>> [x.shape[1] for x in preprocess_many(library)]
    [3, 3, 3]
    >>> bad = {"t": [0.0, 0.01], "position": [[0, 0, 0]] * 2, "quaternion": [[0, 0, 0, 0]] * 2}
    >>> try:
    ...     preprocess_many([library[0], bad])
    ... except InputError as error:
    ...     print(error.field, "|", error.detail)
    recordings[1] | quaternion: sample 0 has norm 0; a rotation needs a unit quaternion (w, x, y, z)
    """
    validated, frames = [], []
    for k, r in enumerate(recordings):
        t, position, quaternion, force, torque, frame = _unpack(r)
        try:
            validated.append(validate_recording(t, position, quaternion, force, torque))
        except InputError as exc:
            raise InputError(f"recordings[{k}]", str(exc)) from None
        frames.append(frame)
    n = len(validated)
    return _features(validated, frames, [None] * n, [None] * n, channels=channels, fs=fs,
                     cutoff=cutoff, order=order, savgol_window=savgol_window,
                     savgol_order=savgol_order)


# Rotation operations are batched up to about this many samples: enough to spread
# scipy's fixed cost per operation, small enough for the temporaries to stay in cache
# (a whole library in one batch is slower than one recording at a time).
_BATCH_SAMPLES = 50_000


def _batches(parts):
    group, size = [], 0
    for part in parts:
        if group and size + len(part[0]) > _BATCH_SAMPLES:
            yield group
            group, size = [], 0
        group.append(part)
        size += len(part[0])
    if group:
        yield group


def _features(recordings, tooth_frames, starts, references, *, channels=DEFAULT_CHANNELS,
              fs: float = 100.0, cutoff: float = 1.0, order: int = 4, savgol_window: int = 31,
              savgol_order: int = 3) -> list[np.ndarray]:
    """Validated recordings to filtered features: `_grid_features`, then `_filtered`."""
    grids = _grid_features(recordings, tooth_frames, starts, references, channels=channels,
                           fs=fs)
    return _filtered([features for _, features in grids], fs=fs, cutoff=cutoff, order=order,
                     savgol_window=savgol_window, savgol_order=savgol_order)


def _grid_features(recordings, tooth_frames, starts, references, *,
                   channels=DEFAULT_CHANNELS, fs: float = 100.0) -> list[tuple[int, np.ndarray]]:
    """The selected channels on the uniform grid, before any filtering.

    Each grid point depends only on the two raw samples around it, so a caller that
    receives samples bit by bit (`mdssb.stream`) can keep what it computed and only
    compute the grid points that new samples reach.

    Returns
    -------
    list of (int, ndarray)
        Per recording: the grid index of its first row (relative to ``start``) and the
        unfiltered features, shape (n_grid, n_channels).
    """
    channels = _check_channels(channels)
    if fs <= 0:
        raise InputError("fs", f"must be positive, got {fs!r}")
    families = {c[0] for c in channels}
    prepared = []
    for recording, tooth_frame, start in zip(recordings, tooth_frames, starts, strict=True):
        # Only the blocks the channels use are moved and resampled (the torque's move to
        # the tooth origin needs the force).
        recording = replace(
            recording,
            position=recording.position if "p" in families else None,
            force=recording.force if families & {"f", "t"} else None,
            torque=recording.torque if "t" in families else None,
        )
        if tooth_frame is not None:
            recording = to_tooth_frame(recording, tooth_frame, orientation=False)
        grid, first = _grid(recording.t, fs, start)
        # The same as resample_uniform followed by feature_matrix, without building the
        # resampled orientations (see _rotation_features_on_grid).
        t = recording.t
        if len(t) == 1 or len(grid) == 0:
            i, alpha = np.zeros(len(grid), dtype=np.int64), np.zeros(len(grid))
            vectors = tuple(None if v is None else np.repeat(v[:1], len(grid), axis=0)
                            for v in (recording.position, recording.force, recording.torque))
        else:
            i, alpha = _intervals(t, np.clip(grid, t[0], t[-1]))
            vectors = _interpolate_vectors(recording, i, alpha)
        prepared.append((recording, first, i, alpha, vectors))
    rotations = [None] * len(prepared)
    if "r" in families:
        parts = [(continuous_quaternions(rec.quaternion), i, alpha, ref, rec.orientation_frame)
                 for (rec, _, i, alpha, _), ref in zip(prepared, references, strict=True)]
        rotations = []
        for group in _batches(parts):
            rotations.extend(_rotation_features_on_grid(group))
    return [(first, _stack_channels(channels, rotation, *vectors) if len(i)
             else np.empty((0, len(channels))))
            for (_, first, i, _, vectors), rotation in zip(prepared, rotations, strict=True)]


def _filtered(blocks, *, fs: float = 100.0, cutoff: float = 1.0, order: int = 4,
              savgol_window: int = 31, savgol_order: int = 3) -> list[np.ndarray]:
    """`lowpass` then `smooth` of each (n, D) block; empty blocks stay empty."""
    out = list(blocks)
    same_length: dict[int, list[int]] = {}
    for k, block in enumerate(blocks):
        if len(block):
            same_length.setdefault(len(block), []).append(k)
    for members in same_length.values():
        # Both filters work column by column, so blocks of one length are filtered side
        # by side in one call: the same numbers, the fixed cost paid once.
        stacked = np.concatenate([blocks[k] for k in members], axis=1)
        stacked = smooth(lowpass(stacked, cutoff, fs, order), savgol_window, savgol_order)
        for k, part in zip(members, np.split(stacked, len(members), axis=1), strict=True):
            out[k] = np.ascontiguousarray(part)
    return out


def _unpack(obj):
    def get(name):
        if isinstance(obj, dict):
            value = obj.get(name)
            if value is None and isinstance(obj.get("samples"), dict):
                value = obj["samples"].get(name)
            return value
        return getattr(obj, name, None)

    if get("t") is None or get("position") is None or get("quaternion") is None:
        raise InputError("preprocess", "pass t, position and quaternion, or a recording object")
    return (get("t"), get("position"), get("quaternion"), get("force"), get("torque"),
            get("tooth_frame"))
