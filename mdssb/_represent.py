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
tapered window's (Parseval), so its values keep the units of the shape and the distance
of a segment to a still one is its energy. Distances *between* segments are smaller
between spectra than between shapes, so a fixed ``m_sim`` does not carry over from one
representation to another; ``m_sim="auto"`` adapts (docs/algorithm.md).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft
from scipy.signal import get_window

from ._errors import InputError
from ._segment import mean_centre

__all__ = ["REPRESENTATIONS", "LevelScale", "represent", "representation_rows",
           "learn_representation", "magnitude_spectrum"]

#: The representations `MDSSB` accepts, the paper's first.
REPRESENTATIONS = ("shape", "spectrum", "shape+level", "spectrum+level")


def check_representation(representation) -> str:
    """The representation's name, or an `InputError` naming ``representation``."""
    if not isinstance(representation, str) or representation not in REPRESENTATIONS:
        raise InputError("representation",
                         f"must be one of {', '.join(REPRESENTATIONS)}; got {representation!r}")
    return representation


def _parts(representation) -> tuple[bool, bool]:
    """Whether a representation is a spectrum, and whether it has the level row."""
    base, _, level = check_representation(representation).partition("+")
    return base == "spectrum", bool(level)


def has_level(representation) -> bool:
    """Whether a representation appends the level row (and so learns a `LevelScale`)."""
    return _parts(representation)[1]


def representation_rows(l_seg: int, representation: str) -> int:
    """Rows of one represented segment: ``l_seg`` samples or ``l_seg // 2 + 1`` bins, +1 level."""
    spectrum, with_level = _parts(representation)
    return (l_seg // 2 + 1 if spectrum else l_seg) + with_level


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
    s *= _taper(l_seg)  # s is mean_centre's own new array
    bins = scipy.fft.rfft(s, axis=1, norm="ortho")
    # |z| as sqrt(re^2 + im^2) in place: np.abs's overflow-safe hypot is slower, and
    # motion data is nowhere near overflow.
    spectrum = np.square(bins.real)
    spectrum += np.square(bins.imag)
    np.sqrt(spectrum, out=spectrum)
    spectrum *= _bin_weights(l_seg)
    return spectrum


class LevelScale:
    """How the level row of a ``+level`` representation is made: centre and weight.

    ``row = weight * (window mean - centre)``: the centre is the library's mean posture,
    so a segment's energy is its distance to a still window there; the weight is
    `learn_representation`'s.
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
        Required for the ``+level`` representations (`learn_representation`).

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
    spectrum, with_level = _parts(representation)
    s = np.asarray(segments, dtype=np.float64)
    out = magnitude_spectrum(s) if spectrum else mean_centre(s)
    if not with_level:
        return out
    if level is None:
        raise ValueError(f"representation {representation!r} needs the library's level scale")
    row = level.weight * (s.mean(axis=1) - level.centre)
    return np.concatenate([out, row[:, None, :]], axis=1)


def learn_representation(per_extraction, representation: str):
    """What a representation learns from a library: its level scale and its centre.

    One pass over the library's windows gives both:

    - for the ``+level`` representations, the `LevelScale`: the centre is the library's
      mean posture, and the weight ``w`` is the smaller of two: the weight at which the
      level and the rest contribute equally to the expected squared distance between two
      random segments (``w**2 * sum of the level's variances = sum of the variances of
      the shape or spectrum values``), and the weight at which a level difference counts
      as much as the same offset of every sample of the window does in the raw window
      (``sqrt(l_seg)`` for the shape, ``sqrt(l_seg // 2 + 1)`` for the Parseval-scaled
      spectrum: ``|x - y|**2 = |shape difference|**2 + l_seg * |level difference|**2``).
      So the level never weighs more than the rest, nor more than it does in the window
      itself, and a posture that hardly varies is not scaled up into noise. Where the
      level does not vary, the weight is the raw window's (any weight gives the same
      clusters then);
    - for the spectrum representations, the centre of the represented segments (the
      library's mean spectrum, the level row's mean being 0), where ``m_sim="auto"``
      measures energies from; None for the shape ones (the still segment).

    Parameters
    ----------
    per_extraction : iterable of ndarray, shape (n_k, l_seg, D)
        The library's windows, one array per extraction (read once, or not at all for
        ``"shape"``).
    representation : str

    Returns
    -------
    level : LevelScale or None
    centre : ndarray of shape (rows, D), or None

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._represent import learn_representation
    >>> rng = np.random.default_rng(0)
    >>> windows = rng.normal(size=(400, 10, 2)) + rng.normal(scale=3.0, size=(400, 1, 2))
    >>> scale, centre = learn_representation([windows], "shape+level")
    >>> part = windows - windows.mean(axis=1, keepdims=True)
    >>> part -= part.mean(axis=0)  # the variance about the library's mean shape
    >>> level = scale.weight * (windows.mean(axis=1) - scale.centre)
    >>> bool(np.isclose((level ** 2).sum(axis=1).mean(), (part ** 2).sum(axis=(1, 2)).mean()))
    True
    >>> centre is None  # the shape's centre is the still segment
    True
    >>> still = rng.normal(size=(400, 10, 2)) + rng.normal(scale=0.01, size=(400, 1, 2))
    >>> bool(learn_representation([still], "shape+level")[0].weight == np.sqrt(10))  # the cap
    True
    """
    spectrum, with_level = _parts(representation)
    if not (spectrum or with_level):
        return None, None
    n = 0
    part_sum = part_sq = level_sum = level_sq = 0.0
    shift = None
    for windows in per_extraction:
        s = np.asarray(windows, dtype=np.float64)
        if not len(s):
            continue
        part = magnitude_spectrum(s) if spectrum else mean_centre(s)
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
        raise ValueError("segments: nothing to learn the representation from")
    part_mean = part_sum / n
    centre = level_sum / n
    level = None
    if with_level:
        part_var = part_sq / n - float(np.sum(part_mean ** 2))
        level_var = level_sq / n - float(np.sum(centre * centre))
        raw = np.sqrt(part_mean.shape[0])  # the level's weight in the raw window
        # Round-off leaves tiny negative or positive variances where there is none.
        tiny = 1e-12 * max(part_sq / n, level_sq / n, 1e-300)
        weight = (min(np.sqrt(part_var / level_var), raw)
                  if part_var > tiny and level_var > tiny else raw)
        level = LevelScale(centre + shift, float(weight))
    if not spectrum:
        return level, None
    if with_level:  # the level rows average to 0: centred on the library's posture
        part_mean = np.concatenate([part_mean, np.zeros((1, part_mean.shape[1]))])
    return level, part_mean
