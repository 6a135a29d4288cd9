"""Seeded synthetic tooth extractions that follow the paper's Table I.

The study's recordings (cadaver jaws, forceps on a robot arm, jaw on a force/torque
sensor) are not public, so demos and tests run on recordings generated here. They
follow docs/algorithm.md's reading of Table I by tooth group: incisors are twisted about
the tooth's long axis (tooth-frame z), molars are rocked buccal/lingual (about the
tooth-frame mesio-distal axis x), canines and premolars get alternating bouts of both,
and the amplitude grows as the tooth loosens. This is the group rule, coarser than the
per-tooth rows of :mod:`mdssb.teeth` (Table I also lists rocking for 12, 22 and the lower
incisors): the synthetic library gives each group one clear signature to recover.

Each recording is raw, as a rig would send it: the pose and wrench are in the sensor
frame, the tooth frame is a random pose in that frame, timestamps jitter and
quaternion signs flip. Consumers have to apply the tooth frame to see the taught
motion, exactly as with real data. The ground truth (which motion element was made
when, and the noise-free rotation in tooth axes) travels with each recording.

Conventions of the tooth frame: z along the long axis, pointing out of the socket
(towards the crown, the direction the tooth is pulled); x mesio-distal, oriented so that
a positive rotation about x tips the crown towards buccal ("rock+"); y completes the
right-handed frame. The tooth frame origin is the tooth's centre of rotation.

The motion model: after an opening rest (the grip), the extraction is a sequence of
bouts; a bout starts and ends at the neutral orientation and in between swings the
tooth from one extreme to the other in strokes (half-cycles, raised-cosine shaped, so
position and velocity are continuous). Short rests separate some bouts. A successful
extraction ends with a short pull along +z (the tooth coming out) and a final rest.

The wrench, in the tooth frame: the socket resists the rotation with a torque about the
tooth origin of ``-k(t) r(t)`` (``r`` the rotation vector, ``k`` 5-20 N m/rad, rising while
the ligament is loaded and dropping as it tears), a lateral force resists tipping the
crown, and a pull along +z ramps up towards the end, peaks as the tooth comes out and
vanishes once it is out. The sensor reports the torque about its own origin,
``tau_sensor = F tau_tooth + p x (F f_tooth)`` for the tooth frame ``(p, F)``, so moving
the wrench back into the tooth frame gives the tooth-local values.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ._errors import InputError
from .teeth import GROUPS
from .teeth import tooth as _tooth  # the public functions take `tooth` as an argument

__all__ = [
    "MOTIONS",
    "Extraction",
    "extraction",
    "library",
    "student_session",
    "local_rotation",
]

#: Ground-truth motion elements; the index is the code stored in ``Extraction.truth``.
#: ``twist+`` is a positive rotation about the tooth's z axis, ``rock+`` a rotation about
#: the tooth's x axis that tips the crown towards buccal.
MOTIONS = ("rest", "twist+", "twist-", "rock+", "rock-")
_REST, _TWIST_POS, _TWIST_NEG, _ROCK_POS, _ROCK_NEG = range(len(MOTIONS))

# Planned channels: the two taught rotation angles.
_Z, _X = 0, 1

# Shortest recording that still holds a grip, a few strokes, the pull and a final rest.
_MIN_DURATION_S = 5.0
# Durations drawn when none is given; the study's recordings are about a minute long.
_DURATION_RANGE_S = (20.0, 90.0)

# Taught peak amplitudes (rad) at full loosening, before the operator's style scales them.
_TWIST_PEAK = (0.17, 0.26)
_ROCK_PEAK = (0.095, 0.175)
# Canines and premolars get both motions; keeping the rock peak within reach of the twist
# peak keeps either motion a visible share of the recording, as Table I intends.
_MIXED_ROCK_MIN_RATIO = 0.8
# Loosening: the first strokes reach this fraction of the final amplitude.
_START_AMPLITUDE = 0.3

# Sensor noise standard deviations (SI units) when ``noise=True``.
_NOISE_POSITION_M = 1e-4
_NOISE_ROTATION_RAD = 1e-3
_NOISE_FORCE_N = 0.2
_NOISE_TORQUE_NM = 0.01
# Timestamp jitter, as a fraction of the sample period; bounded well below half a period
# so that ``t`` stays strictly increasing.
_JITTER_SD = 0.05
_JITTER_MAX = 0.3
# Mean samples between quaternion sign flips of the simulated rig.
_FLIP_EVERY = 400

# Paper-like library composition. The paper does not print per-group counts; it notes
# more molars and incisors than canines, and 71 upper to 61 lower extractions over all
# 132 successful ones.
_GROUP_SHARE = {"incisor": 0.33, "canine": 0.13, "premolar": 0.20, "molar": 0.34}
_UPPER_SHARE = 71 / 132
# Most extractions were made by one surgeon (the paper's noted bias).
_MAIN_OPERATOR_SHARE = 0.7
# The paper's student succeeded in 15 of 22 extractions.
_STUDENT_SUCCESS = 15 / 22
_STUDENT_OPERATOR = "student-1"
# Skill of a student when only the level is given.
_DEFAULT_STUDENT_SKILL = 0.45

_CODES = {
    ("incisor", "upper"): (11, 12, 21, 22),
    ("incisor", "lower"): (31, 32, 41, 42),
    ("canine", "upper"): (13, 23),
    ("canine", "lower"): (33, 43),
    ("premolar", "upper"): (14, 15, 24, 25),
    ("premolar", "lower"): (34, 35, 44, 45),
    ("molar", "upper"): (16, 17, 18, 26, 27, 28),
    ("molar", "lower"): (36, 37, 38, 46, 47, 48),
}
# Third molars are extracted too, but Table I lists first and second molars only.
_MOLAR_WEIGHTS = np.array([1.0, 1.0, 0.35, 1.0, 1.0, 0.35])


@dataclass(frozen=True, eq=False)
class Extraction:
    """One synthetic recording, raw, as a rig would send it.

    Attributes
    ----------
    tooth : int
        FDI code.
    group : str
        Tooth group, one of :data:`mdssb.teeth.GROUPS`.
    operator : str
        Operator id.
    operator_level : str
        ``"expert"`` or ``"student"``.
    successful : bool
        Whether the tooth came out (the recording then ends with the pull).
    specimen : str
        Cadaver jaw id, ``"jaw-NN"``: odd numbers are upper jaws, even numbers lower.
    t : ndarray, shape (T,)
        Sample times in seconds from the first sample, strictly increasing.
    position : ndarray, shape (T, 3)
        Forceps position (m) in the sensor frame.
    quaternion : ndarray, shape (T, 4)
        Forceps orientation in the sensor frame, unit, ``w, x, y, z``. With noise the sign
        flips now and then, as real rigs do.
    force : ndarray, shape (T, 3)
        Force on the jaw (N) in sensor axes (see the module notes for the model).
    torque : ndarray, shape (T, 3)
        Torque (N m) about the sensor origin, in sensor axes.
    tooth_frame : dict
        ``{"position": [3], "quaternion": [4]}``: the tooth's pose in the sensor frame.
    truth : ndarray of int, shape (T,)
        Ground-truth motion element of each sample, an index into :data:`MOTIONS`.
    notes : str
        How the recording was generated (seed, skill), for provenance.

    Notes
    -----
    Instances compare by identity (arrays make field-wise equality ambiguous). The
    noise-free rotation used to generate the recording is kept privately and read with
    :func:`local_rotation`.

    Examples
    --------
    >>> import json
    >>> from mdssb import synthetic
    >>> e = synthetic.extraction(11, seed=0, duration_s=10)
    >>> e.group, e.jaw, e.t.shape, e.position.shape, e.quaternion.shape
    ('incisor', 'upper', (1000,), (1000, 3), (1000, 4))
    >>> body = json.loads(json.dumps(e.to_dict()))  # the body of an upload
    >>> sorted(body["samples"])
    ['force', 'position', 'quaternion', 't', 'torque']
    """

    tooth: int
    group: str
    operator: str
    operator_level: str
    successful: bool
    specimen: str
    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    tooth_frame: dict
    truth: np.ndarray
    notes: str = ""
    _rotvec: np.ndarray | None = field(default=None, repr=False)

    @property
    def jaw(self) -> str:
        """``"upper"`` or ``"lower"``."""
        return _tooth(self.tooth).jaw

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, in seconds."""
        return float(self.t[-1] - self.t[0])

    def to_dict(self) -> dict:
        """The recording as a JSON-ready dict: the body of ``POST /v1/extractions``.

        Returns
        -------
        dict
            Keys ``tooth, operator, operator_level, successful, specimen, notes,
            tooth_frame, samples``; ``samples`` holds ``t, position, quaternion, force,
            torque`` as (nested) lists of floats. Python floats print with enough digits
            to read back bit for bit.
        """
        return {
            "tooth": int(self.tooth),
            "operator": self.operator,
            "operator_level": self.operator_level,
            "successful": bool(self.successful),
            "specimen": self.specimen,
            "notes": self.notes,
            "tooth_frame": {
                "position": [float(v) for v in self.tooth_frame["position"]],
                "quaternion": [float(v) for v in self.tooth_frame["quaternion"]],
            },
            "samples": {
                "t": self.t.tolist(),
                "position": self.position.tolist(),
                "quaternion": self.quaternion.tolist(),
                "force": self.force.tolist(),
                "torque": self.torque.tolist(),
            },
        }


@dataclass(frozen=True)
class _Style:
    """How an operator moves; fixed per operator so their recordings resemble each other."""

    tempo: float  # mean stroke (half-cycle) duration, s
    tempo_jitter: float  # relative per-stroke spread of the stroke duration
    amplitude: float  # scale on the taught peak amplitudes
    growth: float  # exponent of the amplitude's growth with loosening
    rest_prob: float  # chance of a rest between bouts
    rest_s: tuple[float, float]  # range of those rests
    hesitation: float  # chance of a pause after a stroke, inside a bout
    bout: tuple[int, int]  # range of extreme-to-extreme strokes per bout
    off_task: float  # chance that a bout uses the motion Table I does not teach
    coupling: float  # typical off-axis coupling (fraction of the main angle)
    wobble: float  # amplitude of the slow off-axis wander of the hand, rad (0 for experts,
    # whose steadiness is below the rig's noise)
    duration_s: float  # median recording length
    grip_s: tuple[float, float] = (1.0, 2.5)  # opening rest while the forceps take hold


_SURGEONS = {
    # The main surgeon of the library: a steady, even rhythm.
    "surgeon-a": _Style(
        1.0, 0.1, 1.0, 1.0, 0.25, (0.5, 2.0), 0.0, (4, 7), 0.0, 0.03, 0.0, 60.0
    ),
    # Slower and more careful: smaller swings early on, more pauses.
    "surgeon-b": _Style(
        1.25, 0.1, 0.88, 1.4, 0.4, (0.8, 2.0), 0.0, (3, 5), 0.0, 0.035, 0.0, 68.0
    ),
    # Brisk: faster strokes, larger swings, long bouts.
    "surgeon-c": _Style(
        0.85, 0.1, 1.12, 0.8, 0.15, (0.5, 1.5), 0.0, (5, 8), 0.0, 0.025, 0.0, 50.0
    ),
}


def _expert_style(operator: str) -> _Style:
    if operator in _SURGEONS:
        return _SURGEONS[operator]
    # Any other expert gets a style of their own, derived from the name so it is the
    # same in every recording of theirs.
    rng = np.random.default_rng(zlib.crc32(operator.encode("utf-8")))
    low = int(rng.integers(3, 6))
    return _Style(
        tempo=float(rng.uniform(0.8, 1.3)),
        tempo_jitter=0.1,
        amplitude=float(rng.uniform(0.88, 1.12)),
        growth=float(rng.uniform(0.8, 1.4)),
        rest_prob=float(rng.uniform(0.15, 0.4)),
        rest_s=(0.5, 2.0),
        hesitation=0.0,
        bout=(low, low + int(rng.integers(2, 4))),
        off_task=0.0,
        coupling=float(rng.uniform(0.02, 0.04)),
        wobble=0.0,
        duration_s=float(rng.uniform(50.0, 68.0)),
    )


def _student_style(skill: float) -> _Style:
    unskilled = 1.0 - skill
    return _Style(
        tempo=1.1 + 0.3 * unskilled,
        tempo_jitter=0.1 + 0.3 * unskilled,
        amplitude=0.6 + 0.4 * skill,
        growth=1.5,
        rest_prob=0.5 + 0.5 * unskilled,
        rest_s=(1.0, 2.5 + 3.5 * unskilled),
        hesitation=0.4 * unskilled,
        bout=(2, 4),
        off_task=0.6 * unskilled,
        coupling=0.04 + 0.25 * unskilled,
        wobble=0.005 + 0.04 * unskilled,
        duration_s=60.0,
        grip_s=(2.0, 2.0 + 2.0 * unskilled),
    )


# --------------------------------------------------------------------------- validation


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError("seed", f"must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InputError(name, f"must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_positive(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(name, f"must be a positive number, got {value!r}") from None
    if not math.isfinite(number) or number <= 0:
        raise InputError(name, f"must be a positive number, got {value!r}")
    return number


def _check_duration(duration_s) -> float | None:
    if duration_s is None:
        return None
    duration = _check_positive("duration_s", duration_s)
    if duration < _MIN_DURATION_S:
        raise InputError(
            "duration_s", f"{duration_s!r} s is too short; a recording needs at least "
            f"{_MIN_DURATION_S:g} s for the grip, a few strokes and the pull"
        )
    return duration


def _check_operator(operator) -> str:
    if not isinstance(operator, str) or not operator.strip():
        raise InputError("operator", f"must be a non-empty string, got {operator!r}")
    return operator


# ----------------------------------------------------------------------------- helpers


def _ease(x):
    """Raised-cosine step from 0 to 1 on [0, 1]: zero slope at both ends, so no kinks."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))


def _stable_hash(text: str) -> int:
    # Python's own str hash is salted per process; recordings must not depend on it.
    return zlib.crc32(text.encode("utf-8"))


def _apportion(total: int, shares) -> np.ndarray:
    """Integer counts summing to ``total``, proportional to ``shares`` (largest remainder)."""
    shares = np.asarray(shares, dtype=float)
    exact = total * shares / shares.sum()
    counts = np.floor(exact).astype(int)
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: total - counts.sum()]] += 1
    return counts


def _specimen_name(number: int) -> str:
    return f"jaw-{number:02d}"


# ---------------------------------------------------------------------------- planning


class _Plan:
    """Segments of the commanded motion: per segment a duration, a truth code and the
    two taught angles (twist about z, rock about x) it ends at."""

    def __init__(self):
        self.duration: list[float] = []
        self.code: list[int] = []
        self.target: list[tuple[float, float]] = []
        self.now = (0.0, 0.0)

    def rest(self, duration: float) -> None:
        self.duration.append(duration)
        self.code.append(_REST)
        self.target.append(self.now)

    def stroke(self, axis: int, value: float, duration: float) -> None:
        before = self.now[axis]
        if axis == _Z:
            code = _TWIST_POS if value > before else _TWIST_NEG
            self.now = (value, self.now[1])
        else:
            code = _ROCK_POS if value > before else _ROCK_NEG
            self.now = (self.now[0], value)
        self.duration.append(duration)
        self.code.append(code)
        self.target.append(self.now)


def _plan_motion(rng, plan: _Plan, budget: float, taught: tuple[int, ...], style: _Style,
                 peaks: tuple[float, float], rock_bias: float) -> None:
    """Append bouts of strokes to ``plan`` filling ``budget`` seconds, ending at neutral."""
    start = len(plan.duration)
    elapsed = 0.0
    first_axis = int(rng.integers(len(taught)))
    low, high = style.bout

    def step(scale: float) -> float:
        jitter = 1.0 + style.tempo_jitter * (2.0 * rng.random() - 1.0)
        return style.tempo * scale * jitter

    bout = 0
    while bout == 0 or budget - elapsed > style.tempo:
        taught_axis = taught[(first_axis + bout) % len(taught)]
        off_task = rng.random() < style.off_task
        axis = (_X if taught_axis == _Z else _Z) if off_task else taught_axis
        # Motions that are not taught for the tooth are tried timidly.
        peak = peaks[axis] * (0.5 if off_task else 1.0)
        bias = rock_bias if axis == _X else 0.0
        if bias:
            sign = 1.0 if bias > 0 else -1.0  # start towards the side the tooth gives on
        else:
            sign = 1.0 if rng.random() < 0.5 else -1.0
        strokes = int(rng.integers(low, high + 1))
        for i in range(strokes + 1):
            # From neutral to the first extreme is half the travel of a full stroke,
            # so it takes half the time at the same speed.
            duration = step(0.5 if i == 0 else 1.0)
            if i > 0 and elapsed + duration + 0.5 * style.tempo > budget:
                break
            progress = min((elapsed + duration) / budget, 1.0)
            amplitude = peak * (_START_AMPLITUDE + (1 - _START_AMPLITUDE) * progress**style.growth)
            amplitude *= 1.0 + 0.1 * (2.0 * rng.random() - 1.0)
            plan.stroke(axis, sign * amplitude * (1.0 + sign * bias), duration)
            elapsed += duration
            sign = -sign
            if style.hesitation and i < strokes and rng.random() < style.hesitation:
                pause = float(rng.uniform(0.3, 1.2))
                plan.rest(pause)
                elapsed += pause
        duration = step(0.5)
        plan.stroke(axis, 0.0, duration)
        elapsed += duration
        bout += 1
        if budget - elapsed > style.rest_s[0] and rng.random() < style.rest_prob:
            pause = min(float(rng.uniform(*style.rest_s)), budget - elapsed)
            plan.rest(pause)
            elapsed += pause
    gap = budget - elapsed
    if gap > 0.3:
        # The operator pauses before the pull rather than speeding up the last strokes.
        plan.rest(gap)
    else:
        factor = budget / elapsed
        for i in range(start, len(plan.duration)):
            plan.duration[i] *= factor


# ---------------------------------------------------------------------------- rendering


def _wobble(rng, t: np.ndarray, amplitude: float) -> np.ndarray:
    """Slow, smooth wander of the hand on all three axes, zero at the first sample."""
    # Two incommensurate slow sines per axis: smooth, never quite repeating, and cheap.
    omega = 2.0 * np.pi * rng.uniform(0.05, 0.4, size=6)  # rad/s, axis-major pairs
    phases = rng.uniform(0.0, 2.0 * np.pi, size=6)
    weights = rng.uniform(0.5, 1.0, size=6) * amplitude / np.sqrt(2.0)
    waves = np.sin(np.multiply.outer(t, omega) + phases) * weights
    wander = waves.reshape(len(t), 3, 2).sum(axis=2)
    return wander - wander[0]


def _generate(code, *, seed: int, operator: str, level: str, skill: float | None,
              duration_s: float | None, fs: float, noise: bool, successful: bool,
              specimen: str | None) -> Extraction:
    info = _tooth(code)
    style = _student_style(skill) if level == "student" else _expert_style(operator)
    # Motion and rig artefacts come from separate streams, so ``noise=False`` gives the
    # same underlying extraction as ``noise=True`` for the same seed.
    root = np.random.SeedSequence([seed, info.fdi, _stable_hash(operator), _stable_hash(level)])
    motion_seq, rig_seq = root.spawn(2)
    rng = np.random.default_rng(motion_seq)
    rig = np.random.default_rng(rig_seq)

    if duration_s is None:
        group_scale = {"incisor": 0.9, "canine": 1.0, "premolar": 1.0, "molar": 1.15}
        median = style.duration_s * group_scale[info.group]
        duration_s = float(np.clip(rng.lognormal(np.log(median), 0.3), *_DURATION_RANGE_S))
    n = int(round(duration_s * fs))
    if n < 10:
        raise InputError("fs", f"{fs!r} Hz gives {n} samples over {duration_s:g} s; need >= 10")
    span = n / fs

    grip = min(float(rng.uniform(*style.grip_s)), 0.1 * span)
    if successful:
        pull = min(float(rng.uniform(1.5, 3.0)), 0.12 * span)
        final = min(float(rng.uniform(1.0, 2.5)), 0.1 * span)
    else:
        pull = 0.0
        final = min(float(rng.uniform(1.5, 3.0)), 0.12 * span)
    budget = span - grip - pull - final

    twist_peak = float(rng.uniform(*_TWIST_PEAK)) * style.amplitude
    rock_peak = float(rng.uniform(*_ROCK_PEAK)) * style.amplitude
    taught = {"incisor": (_Z,), "molar": (_X,)}.get(info.group, (_Z, _X))
    if len(taught) == 2:
        rock_peak = max(rock_peak, _MIXED_ROCK_MIN_RATIO * twist_peak)
    if info.group == "molar":
        # Table I / the paper's figure 8: upper molars give buccally, lower mostly lingually.
        rock_bias = 0.2 if info.jaw == "upper" else -0.3
    else:
        rock_bias = float(rng.uniform(-0.05, 0.05))

    plan = _Plan()
    plan.rest(grip)
    _plan_motion(rng, plan, budget, taught, style, (twist_peak, rock_peak), rock_bias)
    plan.rest(pull + final)  # the taught angles stay neutral through the pull

    # Fixed geometry of this recording.
    frame = Rotation.random(rng=rng)
    offset = rng.normal(size=3)
    offset *= rng.uniform(0.02, 0.06) / np.linalg.norm(offset)
    # The forceps sit on the crown with a random yaw and a few degrees of tilt.
    grip_rot = Rotation.from_rotvec([*rng.uniform(-0.08, 0.08, 2), rng.uniform(-np.pi, np.pi)])
    crown = np.array([0.0, 0.0, rng.uniform(0.008, 0.012)])
    handle = rng.uniform(0.09, 0.11)
    coupling = style.coupling * rng.uniform(0.5, 1.5, 4) * rng.choice([-1.0, 1.0], 4)
    stiffness = float(rng.uniform(12.0, 20.0))
    stiff_peak_at = float(rng.uniform(0.55, 0.75))
    lateral_gain = float(rng.uniform(30.0, 60.0))  # N/rad of crown tilt
    base_pull = float(rng.uniform(3.0, 8.0))
    peak_pull = float(rng.uniform(20.0, 40.0))
    way_out = rng.uniform(0.012, 0.025) * np.array([*rng.uniform(-0.1, 0.1, 2), 1.0])

    # Sample times: the rig's clock is a little irregular.
    t = np.arange(n) / fs
    if noise:
        # One draw for all the rig's noise; single precision is plenty for noise and
        # halves the cost of drawing it.
        white = rig.standard_normal((n, 13), dtype=np.float32)
        jitter = np.clip(_JITTER_SD * white[:, 0], -_JITTER_MAX, _JITTER_MAX) / fs
        jitter[0] = 0.0
        t = t + jitter

    # Commanded angles: raised cosine from the previous target to this segment's target.
    durations = np.asarray(plan.duration)
    ends = np.cumsum(durations)
    starts = ends - durations
    targets = np.asarray(plan.target)
    sources = np.vstack([[0.0, 0.0], targets[:-1]])
    idx = np.minimum(np.searchsorted(ends, t, side="right"), len(durations) - 1)
    weight = _ease((t - starts[idx]) / durations[idx])
    angles = sources[idx] + (targets[idx] - sources[idx]) * weight[:, None]
    truth = np.asarray(plan.code, dtype=np.int64)[idx]
    twist, rock = angles[:, _Z], angles[:, _X]

    rotvec = np.column_stack([
        rock + coupling[0] * twist,
        coupling[1] * twist + coupling[2] * rock,
        twist + coupling[3] * rock,
    ])
    # The hand's wander is zero at the first sample like everything else, so R(0) is the
    # identity and ``rotvec`` is R(t) R(0)^T itself: the ground truth of local_rotation.
    if style.wobble:
        rotvec += _wobble(rng, t, style.wobble)
    local = Rotation.from_rotvec(rotvec)

    # Stiffness of the socket: rises while the ligament is loaded, drops when it tears.
    t_motion, t_pull = grip, grip + budget
    progress = np.clip((t - t_motion) / budget, 0.0, 1.0)
    drop = 0.7 if successful else 0.2
    stiff = np.where(
        progress < stiff_peak_at,
        0.4 + 0.6 * _ease(progress / stiff_peak_at),
        1.0 - drop * _ease((progress - stiff_peak_at) / (1.0 - stiff_peak_at)),
    )
    pull_force = base_pull * progress**2
    if successful:
        s = np.clip((t - t_pull) / pull, 0.0, 1.0)
        after = t >= t_pull
        stiff = np.where(after, stiff * (1.0 - _ease(s)), stiff)
        rising = base_pull + (peak_pull - base_pull) * _ease(s / 0.4)
        pull_force = np.where(after, rising * (1.0 - _ease((s - 0.4) / 0.6)), pull_force)
        displacement = _ease((s - 0.25) / 0.75)[:, None] * way_out
    else:
        # The operator gives up and lets go; the tooth stays in.
        pull_force = np.where(t >= t_pull, base_pull * (1.0 - _ease((t - t_pull) / final)),
                              pull_force)
        displacement = np.zeros((n, 3))
    stiff = stiff * stiffness

    # Tooth-local pose and wrench.
    position_local = local.apply(crown + grip_rot.apply([0.0, 0.0, handle])) + displacement
    torque_local = -stiff[:, None] * rotvec
    force_local = np.column_stack([
        -lateral_gain * (stiff / stiffness) * rotvec[:, 1],
        lateral_gain * (stiff / stiffness) * rotvec[:, 0],
        pull_force,
    ])

    # Into the sensor frame. The forceps turn with the tooth: O(t) = F exp(r) G, with F
    # the tooth frame and G the grip; F exp(r) = exp(F r) F, so one composition is enough.
    spin = frame.apply(rotvec)
    if noise:
        # Orientation noise as a perturbation of the sensor-side rotation vector.
        spin = spin + _NOISE_ROTATION_RAD * white[:, 1:4]
    # Shaped (1, T) on purpose: scipy composes N-d rotation arrays with its vectorised
    # backend, several times faster than its 1-d path for the same result, and the
    # composition would otherwise dominate the cost of library().
    orientation = Rotation.from_rotvec(spin[None]) * (frame * grip_rot)
    quaternion = orientation.as_quat(scalar_first=True)[0]
    position = offset + frame.apply(position_local)
    force = frame.apply(force_local)
    # Moment about the sensor origin = moment about the tooth origin + r x f.
    torque = frame.apply(torque_local) + np.cross(offset, force)
    if noise:
        position = position + _NOISE_POSITION_M * white[:, 4:7]
        force = force + _NOISE_FORCE_N * white[:, 7:10]
        torque = torque + _NOISE_TORQUE_NM * white[:, 10:13]
    # Hemisphere-continuous first, so the only sign flips are the ones simulated below.
    dots = np.einsum("ij,ij->i", quaternion[1:], quaternion[:-1])
    signs = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    if noise:
        flips = np.cumsum(rig.random(n) < 1.0 / _FLIP_EVERY) % 2
        signs = signs * np.where(flips == 1, -1.0, 1.0)
    quaternion *= signs[:, None]

    if specimen is None:
        parity = 1 if info.jaw == "upper" else 2
        specimen = _specimen_name(2 * int(rng.integers(0, 10)) + parity)
    notes = f"synthetic (mdssb.synthetic): seed={seed}"
    if skill is not None:
        notes += f", skill={skill:.2f}"
    if not noise:
        notes += ", noise-free"
    return Extraction(
        tooth=info.fdi,
        group=info.group,
        operator=operator,
        operator_level=level,
        successful=bool(successful),
        specimen=specimen,
        t=t,
        position=position,
        quaternion=quaternion,
        force=force,
        torque=torque,
        tooth_frame={
            "position": offset.tolist(),
            "quaternion": frame.as_quat(scalar_first=True).tolist(),
        },
        truth=truth,
        notes=notes,
        _rotvec=rotvec,
    )


# --------------------------------------------------------------------------- public API


def extraction(tooth, *, seed=0, operator="surgeon-a", operator_level="expert",
               duration_s=None, fs=100.0, noise=True, successful=True,
               specimen=None) -> Extraction:
    """Generate one synthetic extraction of a tooth.

    Parameters
    ----------
    tooth : int or str
        FDI code; the group decides the motion (incisor: twist, molar: rock, canine and
        premolar: alternating bouts of both).
    seed : int, default 0
        Non-negative seed. The same seed, tooth and operator give the same recording.
    operator : str, default "surgeon-a"
        Operator id. Each operator has a tempo and amplitude style of their own;
        ``surgeon-a``, ``-b`` and ``-c`` are predefined, other names get a style
        derived from the name.
    operator_level : {"expert", "student"}
        A student moves like :func:`student_session` with a middling skill.
    duration_s : float, optional
        Recording length in seconds (at least 5). Drawn from about 20-90 s, around a
        minute, when not given.
    fs : float, default 100.0
        Nominal sample rate in Hz.
    noise : bool, default True
        Add the rig's artefacts: sensor noise, timestamp jitter and quaternion sign
        flips. ``False`` gives a clean recording of the same motion.
    successful : bool, default True
        Whether the tooth comes out; a failed extraction ends without the pull.
    specimen : str, optional
        Cadaver jaw id; drawn (``"jaw-NN"``, odd upper, even lower) when not given.

    Returns
    -------
    Extraction

    Raises
    ------
    InputError
        For an invalid tooth code (the error of :func:`mdssb.teeth.tooth`) or an
        invalid argument, naming it.

    Examples
    --------
    >>> from mdssb import synthetic
    >>> e = synthetic.extraction(11, seed=0, duration_s=10)
    >>> e.tooth, e.group, e.operator, e.successful
    (11, 'incisor', 'surgeon-a', True)

    An incisor is twisted, so its ground truth holds rests and twists only:

    >>> [synthetic.MOTIONS[k] for k in sorted(set(e.truth.tolist()))]
    ['rest', 'twist+', 'twist-']
    """
    info = _tooth(tooth)
    if operator_level not in ("expert", "student"):
        raise InputError(
            "operator_level", f"must be 'expert' or 'student', got {operator_level!r}"
        )
    return _generate(
        info.fdi,
        seed=_check_seed(seed),
        operator=_check_operator(operator),
        level=operator_level,
        skill=_DEFAULT_STUDENT_SKILL if operator_level == "student" else None,
        duration_s=_check_duration(duration_s),
        fs=_check_positive("fs", fs),
        noise=bool(noise),
        successful=bool(successful),
        specimen=specimen,
    )


def student_session(tooth, *, seed=0, skill=0.3, duration_s=40.0) -> Extraction:
    """Generate a student's recording, for demos of live feedback.

    Compared with an expert the student hesitates more (more and longer rests, pauses
    inside bouts), makes less of the taught motion (some bouts use the motion Table I
    does not teach for the tooth, smaller swings), and wobbles more off-axis. The
    tooth comes out at the end.

    Parameters
    ----------
    tooth : int or str
        FDI code.
    seed : int, default 0
        Non-negative seed.
    skill : float, default 0.3
        0 (first attempt) to 1 (moves like an expert, if slower).
    duration_s : float, default 40.0
        Recording length in seconds (at least 5).

    Returns
    -------
    Extraction
        ``operator="student"``, ``operator_level="student"``.

    Examples
    --------
    >>> from mdssb import synthetic
    >>> s = synthetic.student_session(11, seed=0, duration_s=10)
    >>> s.operator, s.operator_level, round(s.duration_s)
    ('student', 'student', 10)
    """
    info = _tooth(tooth)
    try:
        level = float(skill)
    except (TypeError, ValueError):
        raise InputError("skill", f"must be a number in [0, 1], got {skill!r}") from None
    if not 0.0 <= level <= 1.0:
        raise InputError("skill", f"must be a number in [0, 1], got {skill!r}")
    return _generate(
        info.fdi,
        seed=_check_seed(seed),
        operator="student",
        level="student",
        skill=level,
        duration_s=_check_duration(duration_s),
        fs=100.0,
        noise=True,
        successful=True,
        specimen=None,
    )


def _draw_teeth(rng, count: int) -> list[int]:
    """Tooth codes with the paper-like group and jaw balance, in random order."""
    if count == 0:
        return []
    per_group = _apportion(count, [_GROUP_SHARE[g] for g in GROUPS])
    upper_total = int(round(count * _UPPER_SHARE))
    upper = _apportion(upper_total, per_group) if upper_total else np.zeros(len(GROUPS), int)
    codes: list[int] = []
    for group, total, up in zip(GROUPS, per_group, upper, strict=True):
        for jaw, k in (("upper", up), ("lower", total - up)):
            options = _CODES[group, jaw]
            weights = _MOLAR_WEIGHTS / _MOLAR_WEIGHTS.sum() if group == "molar" else None
            codes.extend(int(c) for c in rng.choice(options, size=int(k), p=weights))
    return [codes[i] for i in rng.permutation(len(codes))]


def _assign_specimens(rng, codes: list[int]) -> list[str]:
    """A cadaver jaw per extraction, never the same tooth twice from one jaw."""
    jaws = [_tooth(c).jaw for c in codes]
    names: list[str] = []
    pools: dict[str, list[int]] = {}
    for jaw, parity in (("upper", 1), ("lower", 2)):
        mine = [c for c, j in zip(codes, jaws, strict=True) if j == jaw]
        if not mine:
            continue
        most = max(mine.count(c) for c in set(mine))
        size = max(most, math.ceil(len(mine) / 10))
        pools[jaw] = [2 * i + parity for i in range(size)]
    used: dict[int, set[int]] = {}
    load: dict[int, int] = {}
    for code, jaw in zip(codes, jaws, strict=True):
        free = [s for s in pools[jaw] if code not in used.setdefault(s, set())]
        fewest = min(load.get(s, 0) for s in free)
        choices = [s for s in free if load.get(s, 0) == fewest]
        chosen = choices[int(rng.integers(len(choices)))]
        used[chosen].add(code)
        load[chosen] = load.get(chosen, 0) + 1
        names.append(_specimen_name(chosen))
    return names


def library(n=110, *, seed=0, operators=("surgeon-a", "surgeon-b", "surgeon-c"),
            students=0) -> list[Extraction]:
    """Generate a paper-like library of expert extractions.

    Parameters
    ----------
    n : int, default 110
        Number of successful expert extractions (the paper analysed 110).
    seed : int, default 0
        Non-negative seed; the library is deterministic for a seed.
    operators : sequence of str
        Expert operator ids. The first makes about 70% of the extractions (the paper
        notes that most were made by one surgeon), the others share the rest.
    students : int, default 0
        Extra student extractions appended after the experts' (``operator="student-1"``,
        ``operator_level="student"``); about 15 in 22 succeed, as in the paper, and the
        student's skill grows over the sessions.

    Returns
    -------
    list of Extraction
        ``n + students`` recordings. Groups follow roughly 33% incisors, 13% canines,
        20% premolars and 34% molars; upper to lower jaw about 71:61.

    Examples
    --------
    >>> from mdssb import synthetic
    >>> lib = synthetic.library(6, seed=1)
    >>> [e.group for e in lib]
    ['molar', 'molar', 'premolar', 'incisor', 'incisor', 'canine']
    >>> [e.operator_level for e in synthetic.library(2, seed=1, students=1)]
    ['expert', 'expert', 'student']
    """
    n = _check_count("n", n, 1)
    students = _check_count("students", students, 0)
    seed = _check_seed(seed)
    if isinstance(operators, str):
        operators = (operators,)
    operators = tuple(operators)
    if not operators:
        raise InputError("operators", "must name at least one operator")
    for name in operators:
        _check_operator(name)
    # A stream apart from extraction()'s, so library(seed=0) is not extraction(seed=0).
    rng = np.random.default_rng(np.random.SeedSequence([seed, _stable_hash("library")]))

    codes = _draw_teeth(rng, n)
    if len(operators) == 1:
        shares = [1.0]
    else:
        rest = (1.0 - _MAIN_OPERATOR_SHARE) / (len(operators) - 1)
        shares = [_MAIN_OPERATOR_SHARE] + [rest] * (len(operators) - 1)
    assigned = np.repeat(np.arange(len(operators)), _apportion(n, shares))
    assigned = assigned[rng.permutation(n)]

    student_codes = _draw_teeth(rng, students)
    succeeded = np.zeros(students, dtype=bool)
    succeeded[: int(round(students * _STUDENT_SUCCESS))] = True
    succeeded = succeeded[rng.permutation(students)]
    specimens = _assign_specimens(rng, codes + student_codes)
    seeds = rng.integers(0, 2**31, size=n + students)

    out = [
        _generate(code, seed=int(seeds[i]), operator=operators[assigned[i]], level="expert",
                  skill=None, duration_s=None, fs=100.0, noise=True, successful=True,
                  specimen=specimens[i])
        for i, code in enumerate(codes)
    ]
    for j, code in enumerate(student_codes):
        skill = 0.3 + 0.3 * j / max(students - 1, 1)
        out.append(_generate(
            code, seed=int(seeds[n + j]), operator=_STUDENT_OPERATOR, level="student",
            skill=skill, duration_s=None, fs=100.0, noise=True,
            successful=bool(succeeded[j]), specimen=specimens[n + j],
        ))
    return out


def local_rotation(ext: Extraction) -> np.ndarray:
    """The ground-truth rotation the recording was generated from.

    Parameters
    ----------
    ext : Extraction
        A recording made by this module.

    Returns
    -------
    ndarray, shape (T, 3)
        Rotation vector of ``R(t) R(0)^T`` in tooth-frame axes (rad), noise-free: the
        default feature channels (``rx, ry, rz``, docs/algorithm.md) before filtering.

    Raises
    ------
    InputError
        If ``ext`` was not generated here and so carries no ground truth.

    Examples
    --------
    >>> from mdssb import synthetic
    >>> e = synthetic.extraction(11, seed=0, duration_s=10)
    >>> rotation = synthetic.local_rotation(e)
    >>> rotation.shape, ["rx", "ry", "rz"][int(abs(rotation).max(axis=0).argmax())]
    ((1000, 3), 'rz')
    """
    rotvec = getattr(ext, "_rotvec", None)
    if rotvec is None:
        raise InputError("ext", "carries no ground truth (not generated by mdssb.synthetic)")
    return np.array(rotvec, copy=True)
