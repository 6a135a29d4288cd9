"""The MDSSB estimator: segment, cluster, consolidate, mine (docs/algorithm.md)."""

from __future__ import annotations

import json
import numbers

import numpy as np

from . import mining
from ._auto import (
    choose_m_sim,
    cluster_segments,
    segment_energy,
    shard_bounds,
    stability,
)
from ._cluster import assign
from ._errors import InputError
from ._primitive import Instance, Primitive, describe_primitive, primitive_names
from ._represent import (
    LevelScale,
    check_representation,
    has_level,
    learn_representation,
    represent,
    representation_rows,
)
from ._segment import segment

__all__ = ["MDSSB"]

_FORMAT = "mdssb.library.v1"


def _check_features(features, n_channels: int | None = None) -> list[np.ndarray]:
    """Check every extraction without copying it (a large library may be memory-mapped)."""
    if isinstance(features, np.ndarray) and features.ndim == 2:
        features = [features]
    if isinstance(features, np.ndarray) and features.ndim != 3:
        raise InputError(
            "features", f"expected a list of (T, D) arrays, got an array of shape {features.shape}"
        )
    try:
        features = list(features)
    except TypeError:
        raise InputError("features", "expected a list of (T, D) arrays") from None
    if not features:
        raise InputError("features", "no extractions given")
    out = []
    for k, x in enumerate(features):
        x = np.asarray(x)
        if x.dtype.kind not in "fiu":
            try:
                x = x.astype(np.float64)
            except (TypeError, ValueError):
                raise InputError(f"features[{k}]", "must be a numeric (T, D) array") from None
        if x.ndim != 2:
            raise InputError(f"features[{k}]", f"expected shape (T, D), got {x.shape}")
        finite = np.isfinite(x).all(axis=1)
        if not finite.all():
            raise InputError(f"features[{k}]", f"sample {int(np.argmax(~finite))} is not finite")
        width = out[0].shape[1] if out else n_channels
        if width is not None and x.shape[1] != width:
            raise InputError(f"features[{k}]", f"has {x.shape[1]} channels, expected {width}")
        out.append(x)
    return out


def _label_samples(spans, n_samples) -> list[np.ndarray]:
    """Per-sample primitive ids from each primitive's (extraction, start, end) spans."""
    # int32: one label per sample adds up on a large library (66 M samples at 100x the
    # study), and primitive ids stay small.
    out = [np.full(int(n), -1, dtype=np.int32) for n in n_samples]
    for p, rows in enumerate(spans):
        for extraction, start, end in rows:
            out[extraction][start:end] = p
    return out


# Bound on the segments the stability report re-clusters, so "auto" stays affordable on
# a large library: whole extractions are drawn until the bound is reached.
_STABILITY_SEGMENTS = 20_000


class _Segments:
    """The represented segments of some extractions, one array per extraction.

    Made anew on each iteration, so a large library is never held segmented whole; a
    plain object rather than a generator, so a shard can be sent to another process.
    """

    def __init__(self, features, l_seg: int, representation: str = "shape",
                 level: LevelScale | None = None):
        self.features, self.l_seg = features, l_seg
        self.representation, self.level = representation, level

    def __iter__(self):
        for x in self.features:
            yield represent(segment(np.asarray(x, dtype=np.float64), self.l_seg),
                            self.representation, self.level)


def _name(primitives) -> None:
    """Give every primitive without a name its `primitive_names` name."""
    for p, name in zip(primitives, primitive_names([p.kind for p in primitives]), strict=True):
        p.name = p.name or name


def _jsonable(params):
    if params is None:
        return None
    return {k: list(v) if isinstance(v, tuple) else v for k, v in params.items()}


class MDSSB:
    """Multidimensional self-supervised bootstrapping of movement primitives.

    Parameters
    ----------
    l_seg : int
        Segment length in samples (100 = 1 s at 100 Hz).
    m_sim : float or "auto"
        Similarity threshold on the MSE between represented segments; ``"auto"``
        chooses it from the data: the median segment energy (docs/algorithm.md).
    q : float
        Mining stops once less than ``q`` of the collapsed labels remain unexplained.
    min_cluster_size : int
        Clusters with fewer members become outliers (label -1).
    n_iter : int
        Mining passes; later passes merge primitives that always follow each other.
    fs : float
        Sample rate of the features (for durations in seconds).
    n_bootstrap : int
        Bootstrap resamples for the stability report of ``m_sim="auto"``.
    random_state : int
        Seed for the stability bootstrap.
    n_shards : int
        1 (the default): the paper's single leader-clustering pass over the library.
        More: the extractions are cut into that many contiguous shards, each shard is
        leader clustered alone (so the shards can run in parallel), and the
        consolidation merges clusters across shards with its own rule, before the one
        re-assignment pass. How far that moves the result is in docs/algorithm.md.
    representation : str
        What the clustering compares of each segment: ``"shape"`` (the paper: the
        mean-centred window), ``"spectrum"`` (per channel, the magnitude spectrum of the
        mean-centred window: blind to the phase a movement starts at), ``"shape+level"``
        or ``"spectrum+level"`` (the window's per-channel mean appended, weighted to
        weigh as much as the rest). When to choose which: docs/algorithm.md. Primitives,
        their mean curves and instances are in the time domain whatever it is.

    Attributes
    ----------
    m_sim_ : float
        The threshold used (chosen or given).
    clusters_ : ndarray, shape (K, rows, D)
        Cluster means after consolidation, in the representation's space: ``rows`` is
        ``l_seg`` for ``"shape"``, ``l_seg // 2 + 1`` frequency bins for ``"spectrum"``,
        one more (the level) for the ``+level`` representations.
    level_scale_ : LevelScale or None
        Centre and weight of the level row (``+level`` representations only).
    cluster_sizes_ : ndarray of int, shape (K,)
    segment_labels_ : list of ndarray of int
        One label per segment of each extraction, -1 for outliers.
    segment_distances_ : list of ndarray
        MSE of each segment to its nearest cluster mean.
    sample_labels_ : list of ndarray of int
        One label per sample: the primitive explaining it, or -1.
    primitives_ : list of Primitive
    channels_ : tuple of str
    n_samples_ : list of int
        Length of each training extraction.
    m_sim_search_ : dict or None
        How ``m_sim="auto"`` chose: the rule and the segment energy quantiles.
    stability_ : dict or None
        Label agreement at neighbouring thresholds and over bootstrap resamples
        (``m_sim="auto"`` only).

    Examples
    --------
    >>> from mdssb import MDSSB, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features = preprocess_many(library)
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> model.clusters_.shape[1:], len(model.segment_labels_) == len(features)
    ((100, 3), True)
    >>> sorted({p.kind for p in model.primitives_})
    ['rock', 'twist']

    New data is labelled by the same rule, so a training extraction gets its labels back:

    >>> labels = model.predict(features[:1])[0]
    >>> bool((labels == model.segment_labels_[0]).all())
    True
    """

    def __init__(
        self, l_seg=100, m_sim=0.01, q=0.5, min_cluster_size=3, n_iter=1, fs=100.0,
        n_bootstrap=10, random_state=0, n_shards=1, representation="shape",
    ):
        self.l_seg = l_seg
        self.m_sim = m_sim
        self.q = q
        self.min_cluster_size = min_cluster_size
        self.n_iter = n_iter
        self.fs = fs
        self.n_bootstrap = n_bootstrap
        self.random_state = random_state
        self.n_shards = n_shards
        self.representation = representation

    def get_params(self) -> dict:
        """The constructor's parameters by name, as given (they are checked by `fit`).

        Examples
        --------
        >>> from mdssb import MDSSB
        >>> MDSSB(l_seg=50).get_params()["l_seg"]
        50
        """
        return {k: getattr(self, k) for k in (
            "l_seg", "m_sim", "q", "min_cluster_size", "n_iter", "fs", "n_bootstrap",
            "random_state", "n_shards", "representation")}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"MDSSB({args})"

    # -- validation -------------------------------------------------------------------

    def _check_params(self):
        def integer(name, value, low):
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
                raise InputError(name, f"must be an integer >= {low}, got {value!r}")

        integer("l_seg", self.l_seg, 2)
        integer("min_cluster_size", self.min_cluster_size, 1)
        integer("n_iter", self.n_iter, 1)
        integer("n_bootstrap", self.n_bootstrap, 0)
        integer("n_shards", self.n_shards, 1)
        check_representation(self.representation)
        if not (isinstance(self.m_sim, str) and self.m_sim == "auto"):
            if (isinstance(self.m_sim, bool) or not isinstance(self.m_sim, numbers.Real)
                    or not np.isfinite(self.m_sim) or self.m_sim <= 0):
                raise InputError("m_sim",
                                 f"must be a positive number or 'auto', got {self.m_sim!r}")
        if isinstance(self.q, bool) or not isinstance(self.q, numbers.Real) or not 0 <= self.q <= 1:
            raise InputError("q", f"must lie in [0, 1], got {self.q!r}")
        if not isinstance(self.fs, numbers.Real) or not self.fs > 0:
            raise InputError("fs", f"must be a positive rate in Hz, got {self.fs!r}")

    def _check_fitted(self):
        if not hasattr(self, "clusters_"):
            raise RuntimeError("MDSSB: call fit() (or load a fitted library) first")

    # -- fitting ----------------------------------------------------------------------

    def fit(self, features, channels=None, preprocessing=None, map_=map) -> MDSSB:
        """Learn clusters and primitives from a library of extractions.

        Parameters
        ----------
        features : list of ndarray, shape (T_k, D)
            Preprocessed extractions (see :func:`mdssb.preprocess`), in id order.
        channels : sequence of str, optional
            Channel names; default ``rx, ry, rz`` for three channels, else ``c0, c1, ..``.
        preprocessing : mapping, optional
            The :func:`mdssb.preprocess` settings that made the features; stored with
            the library (``preprocessing_``) so a live labeller repeats them.
        map_ : callable
            With ``n_shards > 1``, runs the shards' leader clustering: ``map`` (the
            default) one after the other, an executor's ``map`` (a process pool's, a
            Dask client's) in parallel. The result does not depend on which.

        Returns
        -------
        self

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> len(model.clusters_), [p.labels for p in model.primitives_]
        (2, [(0, 1)])

        Parameters are checked here, naming the one at fault:

        >>> from mdssb import InputError
        >>> try:
        ...     MDSSB(l_seg=1).fit([x])
        ... except InputError as error:
        ...     print(error.field, "|", error.detail)
        l_seg | must be an integer >= 2, got 1
        """
        self._check_params()
        features = _check_features(features)
        d = features[0].shape[1]
        if channels is None:
            channels = ("rx", "ry", "rz") if d == 3 else tuple(f"c{i}" for i in range(d))
        channels = tuple(str(c) for c in channels)
        if len(channels) != d:
            raise InputError("channels", f"{len(channels)} names for {d} feature columns")
        counts = [len(x) // self.l_seg for x in features]
        if sum(counts) == 0:
            longest = max(len(x) for x in features)
            raise InputError(
                "features", f"no extraction is long enough for one segment "
                f"(l_seg={self.l_seg} samples; the longest has {longest})"
            )
        self.m_sim_search_ = self.stability_ = None
        self.level_scale_, centre = learn_representation(
            (segment(x, self.l_seg) for x in features), self.representation)
        if isinstance(self.m_sim, str):
            self.m_sim_, self.m_sim_search_ = choose_m_sim(
                np.concatenate([segment_energy(s, centre) for s in self._segments(features)]),
                about="the still segment" if centre is None else "the library's mean spectrum",
            )
        else:
            self.m_sim_ = float(self.m_sim)
        # One extraction's segments at a time: the library is never copied whole.
        shards = None if self.n_shards == 1 else [
            _Segments(features[a:b], self.l_seg, self.representation, self.level_scale_)
            for a, b in shard_bounds(len(features), self.n_shards)]
        self.clusters_, self.cluster_sizes_, labels, distances = cluster_segments(
            lambda: self._segments(features), self.m_sim_, self.min_cluster_size, shards, map_
        )
        self.channels_ = channels
        self.preprocessing_ = dict(preprocessing) if preprocessing else None
        self.n_features_in_ = d
        split = np.cumsum(counts)[:-1]
        self.segment_labels_ = np.split(labels, split)
        self.segment_distances_ = np.split(distances, split)
        self.n_samples_ = [len(x) for x in features]
        fragments = mining.split_sequences(self.segment_labels_)
        library = mining.mine_passes(fragments, self.q, self.n_iter).primitives
        spans = self._spans(self.segment_labels_, library)
        self.primitives_ = [
            describe_primitive(p, labels, [Instance(*s) for s in spans[p]], features,
                               channels, self.fs)
            for p, labels in enumerate(library)
        ]
        _name(self.primitives_)
        self.sample_labels_ = _label_samples(spans, self.n_samples_)
        if self.m_sim_search_ is not None:
            self.stability_ = self._stability(features, counts)
        return self

    def _segments(self, features):
        return iter(_Segments(features, self.l_seg, self.representation, self.level_scale_))

    def represent(self, segments) -> np.ndarray:
        """The fitted representation of windows ``(N, l_seg, D)``: what `predict` compares.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1,
        ...               representation="spectrum+level").fit([x], channels=["rz"])
        >>> model.represent(x.reshape(10, 10, 1)).shape  # 6 bins and the level
        (10, 7, 1)
        """
        self._check_fitted()
        return represent(segments, self.representation, self.level_scale_)

    def _stability(self, features, counts) -> dict:
        order = np.random.default_rng(self.random_state).permutation(len(features))
        chosen, total = [], 0
        for k in order:
            if counts[k] and total + counts[k] > _STABILITY_SEGMENTS and chosen:
                break
            chosen.append(k)
            total += counts[k]
        chosen = sorted(chosen)  # keep the fit order
        per_extraction = list(self._segments([features[k] for k in chosen]))
        labels = np.concatenate([self.segment_labels_[k] for k in chosen])
        report = stability(per_extraction, self.m_sim_, self.min_cluster_size, labels,
                           self.n_bootstrap, self.random_state)
        report["n_extractions"] = len(chosen)
        everything = np.concatenate(self.segment_labels_)
        labelled = everything[everything >= 0]
        # A flat-meaned cluster can collect every quiet segment (any segment whose energy
        # is below m_sim is that close to flat); its share tells the user how much.
        report["largest_cluster_share"] = (
            float(np.bincount(labelled).max() / len(everything)) if len(labelled) else 0.0)
        report["outlier_share"] = float(np.mean(everything < 0))
        return report

    # -- labelling --------------------------------------------------------------------

    def _spans(self, segment_labels, library) -> list[list[tuple[int, int, int]]]:
        # Training instances come from the same cutting rule as new data, so relabelling
        # a training extraction gives back exactly its instances.
        fragments = mining.split_sequences(segment_labels)
        instances = mining.encode(fragments, library)
        out: list[list[tuple[int, int, int]]] = [[] for _ in library]
        for p, extraction, start, end in mining.instance_spans(fragments, instances, self.l_seg):
            out[p].append((extraction, start, end))
        return out

    def predict(self, features) -> list[np.ndarray]:
        """Segment labels of new extractions with the learned clusters (-1: none close enough).

        Extractions shorter than ``l_seg`` get an empty label array.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> model.predict([x, x[:35]])[1].tolist()  # the tail shorter than l_seg is left out
        [0, 1, 0]
        """
        self._check_fitted()
        features = _check_features(features, self.n_features_in_)
        return [assign(s, self.clusters_, self.m_sim_)[0] for s in self._segments(features)]

    def primitive_spans(self, segment_labels) -> list[list[dict]]:
        """Primitive instances in labelled extractions, the way mining cut them.

        Parameters
        ----------
        segment_labels : list of ndarray of int
            As returned by :meth:`predict` (or ``segment_labels_``).

        Returns
        -------
        list (one per extraction) of ``{"primitive", "start", "end"}`` dicts in sample
        indices (end exclusive), in time order.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> model.primitive_spans([[0, 1, -1, 0, 1]])
        [[{'primitive': 0, 'start': 0, 'end': 20}, {'primitive': 0, 'start': 30, 'end': 50}]]
        """
        self._check_fitted()
        library = [p.labels for p in self.primitives_]
        per_extraction: list[list[dict]] = [[] for _ in segment_labels]
        for p, spans in enumerate(self._spans(segment_labels, library)):
            for extraction, start, end in spans:
                per_extraction[extraction].append({"primitive": p, "start": int(start),
                                                   "end": int(end)})
        for spans in per_extraction:
            spans.sort(key=lambda s: s["start"])
        return per_extraction

    def sample_labels(self, segment_labels, n_samples) -> list[np.ndarray]:
        """Per-sample primitive ids (-1 unexplained) from segment labels.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> labels = model.sample_labels([[0, 1, -1]], [35])[0]
        >>> labels[::5].tolist()  # every fifth sample: the outlier and the tail are -1
        [0, 0, 0, 0, -1, -1, -1]
        """
        self._check_fitted()
        return _label_samples(self._spans(segment_labels, [p.labels for p in self.primitives_]),
                              n_samples)

    # -- serialisation ----------------------------------------------------------------

    def to_dict(self, include_training: bool = True) -> dict:
        """A JSON-ready description of the fitted library (lossless for float64).

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> data = model.to_dict()
        >>> data["format"], data["channels"], len(data["clusters"])
        ('mdssb.library.v1', ['rz'], 2)
        """
        self._check_fitted()
        out = {
            "format": _FORMAT,
            "params": self.get_params(),
            "m_sim_": self.m_sim_,
            "channels": list(self.channels_),
            "preprocessing": _jsonable(self.preprocessing_),
            "clusters": self.clusters_.tolist(),
            "cluster_sizes": self.cluster_sizes_.tolist(),
            "primitives": [p.to_dict() for p in self.primitives_],
            "m_sim_search": self.m_sim_search_,
            "stability": self.stability_,
            "level_scale": self.level_scale_.to_dict() if self.level_scale_ else None,
        }
        if include_training:
            out["segment_labels"] = [s.tolist() for s in self.segment_labels_]
            out["segment_distances"] = [s.tolist() for s in self.segment_distances_]
            out["n_samples"] = list(self.n_samples_)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> MDSSB:
        """Rebuild a fitted model from :meth:`to_dict` output.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> again = MDSSB.from_dict(model.to_dict(include_training=False))
        >>> again.predict([x])[0].tolist()
        [0, 1, 0, 1, 0, 1, 0, 1, 0, 1]
        """
        if data.get("format") != _FORMAT:
            raise InputError("library", f"format {data.get('format')!r} is not {_FORMAT!r}")
        model = cls(**data["params"])
        model.m_sim_ = float(data["m_sim_"])
        model.channels_ = tuple(data["channels"])
        model.n_features_in_ = len(model.channels_)
        model.preprocessing_ = data.get("preprocessing")
        clusters = np.asarray(data["clusters"], dtype=np.float64)
        model._check_params()
        rows = representation_rows(model.l_seg, model.representation)
        width = rows * model.n_features_in_
        if clusters.size % width or (clusters.size and clusters.shape[-1] != model.n_features_in_):
            raise InputError("library", f"clusters of shape {clusters.shape} do not fit the "
                             f"{model.representation!r} representation ({rows} rows of "
                             f"{model.n_features_in_} channels)")
        model.clusters_ = clusters.reshape(-1, rows, model.n_features_in_)
        scale = data.get("level_scale")
        model.level_scale_ = LevelScale.from_dict(scale) if scale else None
        if has_level(model.representation):
            if model.level_scale_ is None:
                raise InputError("library", f"the {model.representation!r} representation "
                                 "needs its level_scale, and the library has none")
            if model.level_scale_.centre.shape != (model.n_features_in_,):
                raise InputError("library", f"level_scale.centre has shape "
                                 f"{model.level_scale_.centre.shape}, expected "
                                 f"({model.n_features_in_},) for the channels")
        model.cluster_sizes_ = np.asarray(data["cluster_sizes"], dtype=np.int64)
        model.primitives_ = [Primitive.from_dict(p) for p in data["primitives"]]
        _name(model.primitives_)  # a library saved before primitives had names
        model.m_sim_search_ = data.get("m_sim_search")
        model.stability_ = data.get("stability")
        if "segment_labels" in data:
            model.segment_labels_ = [np.asarray(s, dtype=np.int64) for s in data["segment_labels"]]
            model.segment_distances_ = [
                np.asarray(s, dtype=np.float64) for s in data["segment_distances"]
            ]
            model.n_samples_ = [int(n) for n in data["n_samples"]]
            model.sample_labels_ = model.sample_labels(model.segment_labels_, model.n_samples_)
        return model

    def to_json(self, include_training: bool = True) -> str:
        """:meth:`to_dict` as JSON text.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> MDSSB.from_json(model.to_json()).m_sim_ == model.m_sim_
        True
        """
        return json.dumps(self.to_dict(include_training))

    @classmethod
    def from_json(cls, text: str) -> MDSSB:
        """Rebuild a fitted model from :meth:`to_json` output.

        Examples
        --------
        >>> import numpy as np
        >>> from mdssb import MDSSB
        >>> ramp = np.linspace(-1, 1, 10)[:, None]
        >>> x = 0.1 * np.concatenate([ramp, -ramp] * 5)  # two shapes taking turns
        >>> model = MDSSB(l_seg=10, m_sim=1e-4, min_cluster_size=1).fit([x], channels=["rz"])
        >>> again = MDSSB.from_json(model.to_json())
        >>> [p.labels for p in again.primitives_]
        [(0, 1)]
        """
        return cls.from_dict(json.loads(text))
