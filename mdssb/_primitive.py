"""Movement primitives as objects: instances, mean curve, durations, kind.

The last step of MDSSB in docs/algorithm.md ("primitive objects", "Kind of a primitive").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Instance", "Primitive", "describe_primitive", "motion_kind", "primitive_names"]

# A primitive is called a twist (or a rock) when at least this share of its rotation
# energy lies about the long axis (or about the two axes across it); anything more
# even is a compound movement. Two thirds is a clear majority that still tolerates
# the off-axis wobble every hand adds.
_DOMINANT_SHARE = 2 / 3


@dataclass(frozen=True)
class Instance:
    """One occurrence of a primitive: samples ``[start, end)`` of one extraction.

    Examples
    --------
    >>> from mdssb import Instance
    >>> Instance(extraction=0, start=100, end=300).to_dict()
    {'extraction': 0, 'start': 100, 'end': 300}
    """

    extraction: int
    start: int
    end: int

    def to_dict(self) -> dict:
        return {"extraction": self.extraction, "start": self.start, "end": self.end}


@dataclass
class Primitive:
    """A recurring sequence of segment clusters and what it looks like.

    Attributes
    ----------
    id : int
        Index in the library (mining order: the first explains the most data).
    labels : tuple of int
        The cluster sequence.
    instances : list of Instance
    channels : tuple of str
    mean_curve, spread : ndarray, shape (L, D)
        Instances mean-centred, resampled to their median length ``L`` and averaged;
        ``spread`` is the standard deviation across instances.
    duration_s : dict
        ``mean``, ``std``, ``min``, ``median``, ``max`` of the instance durations.
    energy_share : dict
        Each channel's share of the motion energy (sum of squares of the mean-centred
        instances).
    kind : str
        Plain words: ``"twist"``, ``"rock"``, ``"compound"`` (or the dominant channel
        family when rotation channels are not among the features).
    name : str
        What people call it: its kind and its order among the library's primitives of
        that kind, ``"twist 1"``, ``"rock 2"``, ``"rock+twist 1"`` (`primitive_names`).

    Examples
    --------
    Primitives come out of `MDSSB.fit`; here one of two ramps taking turns in ``rz``:

    >>> import numpy as np
    >>> from mdssb import MDSSB, Primitive
    >>> ramp = np.linspace(-1, 1, 10)[:, None]
    >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)
    >>> p = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"]).primitives_[0]
    >>> p.labels, p.kind, p.name, len(p.instances), p.mean_curve.shape
    ((0, 1), 'twist', 'twist 1', 5, (20, 1))
    >>> Primitive.from_dict(p.to_dict()).labels
    (0, 1)
    """

    id: int
    labels: tuple[int, ...]
    instances: list[Instance] = field(default_factory=list)
    channels: tuple[str, ...] = ()
    mean_curve: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    spread: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    duration_s: dict = field(default_factory=dict)
    energy_share: dict = field(default_factory=dict)
    kind: str = "compound"
    name: str = ""

    @property
    def length(self) -> int:
        """Number of cluster labels in the sequence."""
        return len(self.labels)

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "labels": list(self.labels),
            "kind": self.kind,
            "name": self.name,
            "length": self.length,
            "n_instances": len(self.instances),
            "instances": [i.to_dict() for i in self.instances],
            "channels": list(self.channels),
            "mean_curve": self.mean_curve.tolist(),
            "spread": self.spread.tolist(),
            "duration_s": dict(self.duration_s),
            "energy_share": dict(self.energy_share),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Primitive:
        width = len(data.get("channels", ()))
        return cls(
            id=int(data["id"]),
            labels=tuple(int(x) for x in data["labels"]),
            instances=[Instance(int(i["extraction"]), int(i["start"]), int(i["end"]))
                       for i in data.get("instances", [])],
            channels=tuple(data.get("channels", ())),
            mean_curve=np.asarray(data.get("mean_curve", []), dtype=np.float64).reshape(-1, width),
            spread=np.asarray(data.get("spread", []), dtype=np.float64).reshape(-1, width),
            duration_s={k: float(v) for k, v in data.get("duration_s", {}).items()},
            energy_share={k: float(v) for k, v in data.get("energy_share", {}).items()},
            kind=str(data.get("kind", "compound")),
            name=str(data.get("name", "")),
        )


def motion_kind(energy_share: dict) -> str:
    """Name the movement from each channel's energy share.

    With rotation channels: ``twist`` when rotation about the long axis (``rz``)
    dominates, ``rock`` when rotation across it (``rx``, ``ry``) dominates, else
    ``compound``. Without them, the dominant channel family (``translation``,
    ``force``, ``torque``) or ``compound``.

    Examples
    --------
    >>> from mdssb._primitive import motion_kind
    >>> motion_kind({"rx": 0.1, "ry": 0.1, "rz": 0.8}), motion_kind({"rx": 0.5, "rz": 0.5})
    ('twist', 'compound')
    >>> motion_kind({"fx": 0.9, "tz": 0.1})
    'force'
    """
    rotation = {c: e for c, e in energy_share.items() if c in ("rx", "ry", "rz")}
    total = sum(rotation.values())
    if total > 0:
        about_z = rotation.get("rz", 0.0) / total
        if about_z >= _DOMINANT_SHARE:
            return "twist"
        if 1 - about_z >= _DOMINANT_SHARE:
            return "rock"
        return "compound"
    families = {"p": "translation", "f": "force", "t": "torque"}
    shares: dict[str, float] = {}
    for c, e in energy_share.items():
        shares[families.get(c[0], c)] = shares.get(families.get(c[0], c), 0.0) + e
    total = sum(shares.values())
    if total > 0:
        name, share = max(shares.items(), key=lambda kv: kv[1])
        if share / total >= _DOMINANT_SHARE:
            return name
    return "compound"


# Table I's word for a compound movement.
_KIND_WORDS = {"compound": "rock+twist"}


def movement_label(kind: str) -> str:
    """What tables and names call a movement kind: Table I's "rock+twist" for a
    compound, else the kind itself.

    Examples
    --------
    >>> from mdssb._primitive import movement_label
    >>> movement_label("compound"), movement_label("twist")
    ('rock+twist', 'twist')
    """
    return _KIND_WORDS.get(kind, kind)


def primitive_names(kinds) -> list[str]:
    """Each primitive's name: its kind and its order among those of that kind.

    Mining orders a library's primitives by how much they explain, so "twist 1" is the
    twisting primitive that explains most.

    Examples
    --------
    >>> from mdssb._primitive import primitive_names
    >>> primitive_names(["rock", "twist", "rock", "compound"])
    ['rock 1', 'twist 1', 'rock 2', 'rock+twist 1']
    """
    seen: dict[str, int] = {}
    names = []
    for kind in kinds:
        seen[kind] = seen.get(kind, 0) + 1
        names.append(f"{movement_label(kind)} {seen[kind]}")
    return names


def _resample(curves: np.ndarray, length: int) -> np.ndarray:
    """Linearly resample a stack of equal-length curves (n, L, D) to ``length`` samples."""
    if curves.shape[1] == length:
        return curves
    position = np.linspace(0.0, curves.shape[1] - 1, length)
    i = np.minimum(position.astype(np.int64), curves.shape[1] - 2)
    w = (position - i)[None, :, None]
    return curves[:, i] * (1 - w) + curves[:, i + 1] * w


def describe_primitive(
    pid: int, labels, instances, features, channels, fs: float = 100.0
) -> Primitive:
    """Build a :class:`Primitive` from its instances in the training features.

    Parameters
    ----------
    pid : int
    labels : sequence of int
    instances : sequence of Instance
    features : list of ndarray, shape (T_k, D)
        The features the instances index into.
    channels : sequence of str
    fs : float
        Sample rate of the features, for durations in seconds.
    """
    channels = tuple(channels)
    d = len(channels)
    curves = [features[i.extraction][i.start : i.end] for i in instances]
    curves = [c for c in curves if len(c)]
    if not curves:
        empty = np.empty((0, d))
        return Primitive(pid, tuple(labels), list(instances), channels, empty, empty.copy(),
                         {}, {c: 0.0 for c in channels}, "compound")
    lengths = np.array([len(c) for c in curves])
    median = int(np.median(lengths))
    # Instances span whole segments, so there are few distinct lengths: centre and
    # resample each length's stack at once.
    stacks = []
    for n in np.unique(lengths):
        group = np.stack([c for c in curves if len(c) == n]).astype(np.float64)
        stacks.append(group - group.mean(axis=1, keepdims=True))
    energy = sum(np.einsum("ntd,ntd->d", g, g) for g in stacks)
    stack = np.concatenate([_resample(g, median) if median > 1 else g[:, :1] for g in stacks])
    share = energy / energy.sum() if energy.sum() > 0 else np.zeros(d)
    energy_share = {c: float(s) for c, s in zip(channels, share, strict=True)}
    seconds = lengths / fs
    duration = {
        "mean": float(seconds.mean()), "std": float(seconds.std()), "min": float(seconds.min()),
        "median": float(np.median(seconds)), "max": float(seconds.max()),
    }
    return Primitive(
        pid, tuple(int(x) for x in labels), list(instances), channels, stack.mean(axis=0),
        stack.std(axis=0), duration, energy_share, motion_kind(energy_share),
    )
