"""What the clustering compares of each segment: its representation (docs/algorithm.md).

The paper compares mean-centred windows ("shape"). Three more representations are
options a researcher chooses with evidence:

- ``"spectrum"``: per channel, the magnitude spectrum of the mean-centred window, so two
  windows of one periodic movement started at different phases look alike;
- ``"shape+level"`` and ``"spectrum+level"``: the same with the window's per-channel mean
  (the posture) appended as one more row, weighted so that, over the library, the level
  and the rest contribute equally to the distance between two segments.

Every representation of a batch of windows ``(N, l_seg, D)`` is an array
``(N, rows, D)``, compared by the same MSE, so leader clustering, consolidation and
assignment do not change. The spectrum is scaled so that its mean square equals the
tapered window's (Parseval), so one ``m_sim`` means the same in every representation and
``m_sim="auto"`` keeps its meaning: the distance of a segment to a still one is its energy.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.signal import get_window

from ._errors import InputError
from ._segment import mean_centre

__all__ = ["REPRESENTATIONS", "LevelScale", "represent", "representation_rows",
           "level_scale", "magnitude_spectrum"]

#: The representations `MDSSB` accepts, the paper's first.
REPRESENTATIONS = ("shape", "spectrum", "shape+level", "spectrum+level")


def check_representation(representation) -> str:
    """The representation's name, or an `InputError` naming ``representation``."""
    if not isinstance(representation, str) or representation not in REPRESENTATIONS:
        raise InputError("representation",
                         f"must be one of {', '.join(REPRESENTATIONS)}; got {representation!r}")
    return representation


def representation_rows(l_seg: int, representation: str) -> int:
    """Rows of one represented segment: ``l_seg`` samples or ``l_seg // 2 + 1`` bins, +1 level."""
    base, _, level = check_representation(representation).partition("+")
    rows = l_seg if base == "shape" else l_seg // 2 + 1
    return rows + bool(level)


@functools.lru_cache(maxsize=16)
def _taper(l_seg: int) -> np.ndarray:
    # The periodic ("DFT-even") Hann window, the one meant for spectral analysis, scaled
    # to a mean square of 1 so a stationary signal keeps its energy on average.
    w = get_window("hann", l_seg)
    return (w / np.sqrt(np.mean(w * w)))[:, None]


@functools.lru_cache(maxsize=16)
def _bin_weights(l_seg: int) -> np.ndarray:
    # One-sided spectrum: every bin but DC (and Nyquist for even l_seg) stands for two
    # conjugate bins. sqrt(2) there makes the sum of squares equal the window's
    # (Parseval with the "ortho" DFT); sqrt(bins / l_seg) then makes the *mean* square
    # over bins equal the mean square over samples, so the MSE keeps the units of the
    # shape representation.
    bins = l_seg // 2 + 1
    weights = np.full(bins, np.sqrt(2.0))
    weights[0] = 1.0
    if l_seg % 2 == 0:
        weights[-1] = 1.0
    return (weights * np.sqrt(bins / l_seg))[:, None]


def magnitude_spectrum(segments) -> np.ndarray:
    """Per channel, the magnitude spectrum of each mean-centred, Hann-tapered window.

    Parameters
    ----------
    segments : array_like, shape (N, l_seg, D)
        Windows as cut by `segment` (raw or already mean-centred).

    Returns
    -------
    ndarray, shape (N, l_seg // 2 + 1, D)
        Bins 0 .. fs/2 of each channel, scaled so that the mean square over bins equals
        the mean square of the tapered window over samples.

    Examples
    --------
    A movement's spectrum does not depend on where in its cycle the window starts:

    >>> import numpy as np
    >>> from mdssb._represent import magnitude_spectrum
    >>> t = np.arange(100) / 100
    >>> a = np.sin(2 * np.pi * 3 * t)[None, :, None]
    >>> b = np.sin(2 * np.pi * 3 * t + 1.0)[None, :, None]
    >>> bool(np.allclose(magnitude_spectrum(a), magnitude_spectrum(b)))
    True
    >>> round(float(np.mean(magnitude_spectrum(a) ** 2)), 6)  # its mean square: sin's 1/2
    0.5
    """
    s = mean_centre(segments)
    if s.ndim != 3:
        raise ValueError(f"segments: expected shape (N, l_seg, D), got {s.shape}")
    l_seg = s.shape[1]
    spectrum = np.abs(np.fft.rfft(s * _taper(l_seg), axis=1, norm="ortho"))
    return spectrum * _bin_weights(l_seg)


class LevelScale:
    """How the level row of a ``+level`` representation is made: centre and weight.

    ``row = weight * (window mean - centre)``: the centre is the library's mean posture,
    so a segment's energy is its distance to a still window there; the weight equalises
    the level's and the rest's variance over the library (`level_scale`).
    """

    def __init__(self, centre, weight: float):
        self.centre = np.asarray(centre, dtype=np.float64)
        self.weight = float(weight)

    def to_dict(self) -> dict:
        return {"centre": self.centre.tolist(), "weight": self.weight}

    @classmethod
    def from_dict(cls, data) -> LevelScale:
        return cls(data["centre"], data["weight"])


def represent(segments, representation: str = "shape", level: LevelScale | None = None):
    """The representation of windows that the clustering compares.

    Parameters
    ----------
    segments : array_like, shape (N, l_seg, D)
        Windows as cut by `segment`.
    representation : str
        One of `REPRESENTATIONS`.
    level : LevelScale
        Required for the ``+level`` representations (`level_scale` of the library).

    Returns
    -------
    ndarray, shape (N, representation_rows(l_seg, representation), D)

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._represent import LevelScale, represent
    >>> windows = np.ones((2, 4, 1)) * np.array([1.0, 3.0])[:, None, None]
    >>> represent(windows).shape, represent(windows, "spectrum").shape
    ((2, 4, 1), (2, 3, 1))
    >>> represent(windows, "shape+level", LevelScale([2.0], 0.5))[:, -1, 0].tolist()
    [-0.5, 0.5]
    """
    base, _, with_level = check_representation(representation).partition("+")
    s = np.asarray(segments, dtype=np.float64)
    out = mean_centre(s) if base == "shape" else magnitude_spectrum(s)
    if not with_level:
        return out
    if level is None:
        raise ValueError(f"representation {representation!r} needs the library's level scale")
    row = level.weight * (s.mean(axis=1) - level.centre)
    return np.concatenate([out, row[:, None, :]], axis=1)


def level_scale(per_extraction, representation: str, *, with_centre: bool = False):
    """Centre and weight of the level row, from a library's windows.

    The weight ``w`` makes the expected squared distance between two random segments of
    the library split evenly: ``w**2 * E|level - centre|**2 = E|part - mean part|**2``
    (sums over the level's ``D`` values and the ``rows * D`` values of the shape or
    spectrum). Where either side does not vary, the weight is 1 (any weight gives the
    same clusters then).

    Parameters
    ----------
    per_extraction : iterable of ndarray, shape (n_k, l_seg, D)
        The library's windows, one array per extraction (read once).
    representation : str
        A ``+level`` representation.
    with_centre : bool
        Also return the mean of the represented segments (the centre ``m_sim="auto"``
        measures the spectrum's energy from), which this pass has at hand.

    Returns
    -------
    LevelScale, or (LevelScale, ndarray of shape (rows, D)) with ``with_centre``

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._represent import level_scale
    >>> rng = np.random.default_rng(0)
    >>> windows = rng.normal(size=(400, 10, 2)) + rng.normal(scale=3.0, size=(400, 1, 2))
    >>> scale = level_scale([windows], "shape+level")
    >>> part = windows - windows.mean(axis=1, keepdims=True)
    >>> part -= part.mean(axis=0)  # the variance about the library's mean shape
    >>> level = scale.weight * (windows.mean(axis=1) - scale.centre)
    >>> bool(np.isclose((level ** 2).sum(axis=1).mean(), (part ** 2).sum(axis=(1, 2)).mean()))
    True
    """
    base = check_representation(representation).partition("+")[0]
    n = 0
    part_sum = part_sq = level_sum = level_sq = 0.0
    shift = None
    for windows in per_extraction:
        s = np.asarray(windows, dtype=np.float64)
        if not len(s):
            continue
        part = mean_centre(s) if base == "shape" else magnitude_spectrum(s)
        means = s.mean(axis=1)
        # Sums about the first window's level, so a posture far from 0 (a position in
        # metres) does not cancel the variance away in round-off.
        shift = means[0] if shift is None else shift
        means = means - shift
        n += len(s)
        part_sum = part_sum + part.sum(axis=0)
        part_sq += float(np.sum(part * part))
        level_sum = level_sum + means.sum(axis=0)
        level_sq += float(np.sum(means * means))
    if n == 0:
        raise ValueError("segments: nothing to scale")
    centre = level_sum / n
    part_var = part_sq / n - float(np.sum((part_sum / n) ** 2))
    level_var = level_sq / n - float(np.sum(centre * centre))
    centre = centre + shift
    # Round-off leaves tiny negative or positive variances where there is none.
    tiny = 1e-12 * max(part_sq / n, level_sq / n, 1e-300)
    weight = np.sqrt(part_var / level_var) if part_var > tiny and level_var > tiny else 1.0
    scale = LevelScale(centre, weight)
    if not with_centre:
        return scale
    # The level rows average to 0: they are centred on the library's mean posture.
    return scale, np.concatenate([part_sum / n, np.zeros((1, len(centre)))])
