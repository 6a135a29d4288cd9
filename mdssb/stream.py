"""Labelling a recording while it is made (docs/live.md; the rule in docs/algorithm.md).

`StreamingLabeller` takes raw samples in any batch size and at irregular times, and
emits an event for every completed window and every primitive instance. It computes
the features on the session's grid once per grid point as samples arrive, and filters
each window in a chunk: the zero-phase filter needs samples after a window, so a
window is labelled once ``lookahead_s`` of signal past its end has arrived, and
``context_s`` of signal before it is included so the filter has settled by the
window's first sample. Each window then gets the label `MDSSB.predict` gives it, to
within the filter's edge effects; when each push readies at most one window (as a
rig's messages do), the label does not depend on how the samples were batched.

Primitive events come from the same cutting rule mining used, applied to the
session's labels so far; an instance is reported once the run of its last cluster
has closed (the next window has another label) or the session ends.
"""

from __future__ import annotations

import json

import numpy as np

from ._cluster import assign
from ._errors import InputError
from ._model import MDSSB
from ._preprocess import Recording, _filtered, _frame, _grid_features, validate_recording

__all__ = ["StreamingLabeller"]

#: Longest gap between consecutive samples a labeller takes (see `push`).
MAX_GAP_S = 600.0
#: Decimals of a ``segment`` event's ``motion`` values: 1e-4 rad is 0.006 degrees, far
#: below what a plot shows, and keeps a session's stored event log small.
MOTION_DECIMALS = 4
_GRID_KEYS = ("channels", "fs")
_FILTER_KEYS = ("fs", "cutoff", "order", "savgol_window", "savgol_order")
_PREPROCESS_KEYS = ("channels", "fs", "cutoff", "order", "savgol_window", "savgol_order")


def _load(model_or_library) -> MDSSB:
    if isinstance(model_or_library, MDSSB):
        model = model_or_library
    elif isinstance(model_or_library, dict):
        model = MDSSB.from_dict(model_or_library)
    elif isinstance(model_or_library, str | bytes):
        model = MDSSB.from_dict(json.loads(model_or_library))
    else:
        raise InputError("model_or_library", "expected a fitted MDSSB, its to_dict() or JSON")
    model._check_fitted()
    return model


class StreamingLabeller:
    """Label a live recording with a fitted primitive library.

    Parameters
    ----------
    model_or_library : MDSSB or dict or str
        A fitted model, or its ``to_dict()`` / ``to_json()`` form.
    lookahead_s : float
        Signal needed past a window's end before it is labelled (default 1 s).
    tooth_frame : mapping, optional
        The tooth's pose in the sensor frame, as for :func:`mdssb.preprocess`.
    preprocessing : mapping, optional
        Keyword arguments of :func:`mdssb.preprocess`; default what the library was
        fitted with (``model.preprocessing_``), else the defaults with its channels.
    context_s : float
        Signal kept before a window for the filter to settle.
    motion_hz : float, optional
        Also give each ``segment`` event a ``motion``: the window's feature values
        (filtered, as they were labelled) at about this rate, a list per channel keyed by
        the channel's name (``{"rx": [...], ...}``, so that a display needs nothing else
        to name them), rounded to `MOTION_DECIMALS` decimals; for a display that plots
        the motion as it is labelled. None (the default): no ``motion``.

    Attributes
    ----------
    n_samples : int
        Raw samples received.
    n_segments : int
        Windows labelled.
    segment_labels : list of int
        Cluster of each labelled window (-1: none close enough).
    primitives : list of dict
        Primitive instances reported so far.

    Examples
    --------
    >>> from mdssb import MDSSB, preprocess_many, synthetic
    >>> from mdssb.stream import StreamingLabeller
    >>> features = preprocess_many(synthetic.library(6, seed=1))
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> e = synthetic.student_session(11, seed=2, duration_s=12)
    >>> labeller = StreamingLabeller(model, tooth_frame=e.tooth_frame)
    >>> events = []
    >>> for i in range(0, len(e.t), 10):  # ten samples a message, as a rig sends them
    ...     rows = slice(i, i + 10)
    ...     events += labeller.push(e.t[rows], e.position[rows], e.quaternion[rows])
    >>> events += labeller.end()
    >>> [ev["segment"] for ev in events if ev["type"] == "segment"]
    [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
    >>> sorted(events[0])  # doctest: +NORMALIZE_WHITESPACE
    ['cluster', 'distance', 'end', 'segment', 'start', 't_end', 't_start', 'type']
    >>> labeller.n_samples == len(e.t), labeller.n_segments
    (True, 11)
    """

    def __init__(self, model_or_library, lookahead_s: float = 1.0, *, tooth_frame=None,
                 preprocessing=None, context_s: float = 2.0,
                 motion_hz: float | None = None):
        self.model = _load(model_or_library)
        if not lookahead_s >= 0:
            raise InputError("lookahead_s", f"must be >= 0, got {lookahead_s!r}")
        if not context_s >= 0:
            raise InputError("context_s", f"must be >= 0, got {context_s!r}")
        self.lookahead_s = float(lookahead_s)
        self.context_s = float(context_s)
        # A bad frame is refused here, when the session starts, not at its first window.
        self._tooth_frame = None if tooth_frame is None else _frame(tooth_frame)
        self.tooth_frame = tooth_frame
        params = dict(getattr(self.model, "preprocessing_", None) or {})
        params.setdefault("channels", tuple(self.model.channels_))
        params.update(preprocessing or {})
        unknown = set(params) - set(_PREPROCESS_KEYS)
        if unknown:
            raise InputError("preprocessing", f"unknown settings {sorted(unknown)}")
        if tuple(params["channels"]) != tuple(self.model.channels_):
            raise InputError(
                "preprocessing.channels", f"{list(params['channels'])} differ from the "
                f"library's {list(self.model.channels_)}"
            )
        self.preprocessing = params
        self.fs = float(params.get("fs", self.model.fs))
        self.l_seg = self.model.l_seg
        if motion_hz is not None and not 0 < motion_hz <= self.fs:
            raise InputError("motion_hz", f"must be in (0, {self.fs:g}], got {motion_hz!r}")
        #: Grid points between two ``motion`` values; None: segment events carry none.
        self._motion_step = (None if motion_hz is None
                             else max(int(round(self.fs / motion_hz)), 1))
        self._library = [p.labels for p in self.model.primitives_]
        self._longest = max((len(p) for p in self._library), default=1)
        self.n_samples = 0
        self.n_segments = 0
        self.segment_labels: list[int] = []
        self.primitives: list[dict] = []
        self._ended = False
        self._t0 = None
        self._reference = None
        self._parts: list[tuple[np.ndarray, ...]] = []
        # Grid features before filtering, from grid index _grid_lo on: each grid point
        # depends only on the raw samples around it, so it is computed once, not again
        # for every window whose filter context it lies in.
        self._grid_lo = 0
        self._grid_rows = np.empty((0, len(self.model.channels_)))
        self._context = int(round(self.context_s * self.fs))
        self._lookahead = int(np.floor(self.lookahead_s * self.fs + 1e-6))
        self._settled = 0  # first window that may still start an unreported instance

    # -- input ------------------------------------------------------------------------

    def push(self, t, position, quaternion, force=None, torque=None, *,
             label: bool = True) -> list[dict]:
        """Add samples (one or many rows) and return the events they complete.

        Parameters
        ----------
        t, position, quaternion, force, torque : array_like
            One sample or rows of samples, as for :func:`mdssb.preprocess`.
        label : bool, default True
            False only stores the samples; :meth:`label_many` then labels several
            labellers' ready windows at once.

        Raises
        ------
        InputError
            For invalid samples (as :func:`mdssb.validate_recording`, with the same
            fields), or a time not after the last sample's (field ``"t"``).
        ValueError
            For a push after :meth:`end`.
        """
        if self._ended:
            raise ValueError("push: the session has ended")
        try:
            t = np.atleast_1d(np.asarray(t, dtype=np.float64))
            rows = [None if a is None else np.atleast_2d(np.asarray(a, dtype=np.float64))
                    for a in (position, quaternion, force, torque)]
        except (TypeError, ValueError):
            # Something is not numbers: the recording check names the array at fault.
            validate_recording(t, position, quaternion, force, torque)
            raise
        if len(t) == 0:
            return []
        recording = validate_recording(t, *rows)
        if self._parts and t[0] <= self._parts[-1][0][-1]:
            raise InputError(
                "t", f"{t[0]!r} does not follow the last sample ({self._parts[-1][0][-1]!r})"
            )
        # Every window of a gap is filled and labelled, so a clock or unit error of
        # hours would mean millions of windows; no rig pauses that long mid-extraction.
        steps = np.diff(t, prepend=self._parts[-1][0][-1] if self._parts else t[0])
        if steps.max() > MAX_GAP_S:
            i = int(np.argmax(steps))
            raise InputError("t", f"jumps by {steps[i]:.6g} s at sample {i}; gaps of more "
                             f"than {MAX_GAP_S:g} s between samples are refused")
        if self._t0 is None:
            self._t0 = float(recording.t[0])
            self._reference = recording.quaternion[0].copy()
        self._parts.append((recording.t, recording.position, recording.quaternion,
                            recording.force, recording.torque))
        self.n_samples += len(t)
        return self._label(final=False) if label else []

    def label(self) -> list[dict]:
        """Label what is ready of samples pushed with ``label=False``."""
        return self._label(final=False) if self._parts and not self._ended else []

    @staticmethod
    def label_many(labellers) -> list[list[dict]]:
        """Label the ready windows of several labellers in one go.

        The same events as each labeller's own :meth:`push` would give, but the
        rotation maths of all of them runs as one batch, which spreads scipy's fixed
        cost per operation (most of the cost of one window) over all of them.

        Returns
        -------
        list of list of dict
            The events of each labeller, in the order given.
        """
        return StreamingLabeller._label_all(labellers, final=False)

    def end(self) -> list[dict]:
        """Label what is left (no lookahead needed: nothing more will come)."""
        if self._ended:
            return []
        events = self._label(final=True) if self._parts else []
        self._ended = True
        return events

    @property
    def ready_at(self) -> float | None:
        """The sample time from which the next window can be labelled.

        A caller receiving many small batches can hold them until a sample reaches
        this time and push them at once: the events are the same, the fixed cost of
        a push is paid once. None before the first sample.
        """
        if self._t0 is None:
            return None
        return self._window_end_time(self.n_segments) + self.lookahead_s

    # -- work -------------------------------------------------------------------------

    def _window_end_time(self, k: int) -> float:
        return self._t0 + ((k + 1) * self.l_seg - 1) / self.fs

    def _buffer(self):
        if len(self._parts) > 1:
            columns = []
            for i in range(5):
                pieces = [p[i] for p in self._parts]
                columns.append(None if pieces[0] is None else np.concatenate(pieces))
            self._parts = [tuple(columns)]
        return self._parts[0]

    def _label(self, final: bool) -> list[dict]:
        return StreamingLabeller._label_all([self], final)[0]

    @staticmethod
    def _label_all(labellers, final: bool) -> list[list[dict]]:
        first = {}
        for k, labeller in enumerate(labellers):
            first.setdefault(id(labeller), k)  # a labeller listed twice is labelled once
        plans = [labeller._plan(final)
                 if labeller._parts and not labeller._ended and first[id(labeller)] == k
                 else None for k, labeller in enumerate(labellers)]
        groups: dict[str, list[int]] = {}
        for k, (labeller, plan) in enumerate(zip(labellers, plans, strict=True)):
            if plan is not None:
                key = json.dumps(labeller.preprocessing, sort_keys=True, default=list)
                groups.setdefault(key, []).append(k)
        chunks: dict[int, np.ndarray] = {}
        for members in groups.values():
            chosen = [labellers[k] for k in members]
            settings = chosen[0].preprocessing
            grids = _grid_features(
                [plans[k][1] for k in members], [lb._tooth_frame for lb in chosen],
                [lb._t0 for lb in chosen], [lb._reference for lb in chosen],
                **{key: settings[key] for key in _GRID_KEYS if key in settings})
            blocks = [lb._chunk(plans[k][0], final, *grid)
                      for k, lb, grid in zip(members, chosen, grids, strict=True)]
            filtered = _filtered(blocks, **{key: settings[key] for key in _FILTER_KEYS
                                            if key in settings})
            chunks.update(zip(members, filtered, strict=True))
        events, changed = [], []
        for k, labeller in enumerate(labellers):
            if k in chunks:
                segments, moved = labeller._apply(plans[k][0], chunks[k], final)
            else:  # with no window left to label, the end still closes the open instances
                segments, moved = [], final and first[id(labeller)] == k
            events.append(segments)
            if moved:
                changed.append(k)
        found = StreamingLabeller._instances([labellers[k] for k in changed], final)
        for k, instances in zip(changed, found, strict=True):
            events[k].extend(instances)
        return events

    def _plan(self, final: bool):
        """(windows ready, the raw samples that reach new grid points), or None."""
        last_t = self._parts[-1][0][-1]
        ready = self.n_segments
        while last_t >= self._window_end_time(ready) + (0.0 if final else self.lookahead_s):
            ready += 1
        if ready == self.n_segments:
            return None
        t, position, quaternion, force, torque = self._buffer()
        lo = self._first_raw_needed(t)
        fresh = Recording(t[lo:], position[lo:], quaternion[lo:],
                          None if force is None else force[lo:],
                          None if torque is None else torque[lo:])
        return ready, fresh

    def _chunk(self, ready: int, final: bool, first: int, rows: np.ndarray) -> np.ndarray:
        """Keep the new grid rows; the unfiltered rows the ready windows are filtered in.

        The chunk runs from ``context_s`` before the first ready window to exactly
        ``lookahead_s`` past the last (to the end when ``final``), so the label of a
        window readied alone does not depend on how the samples were batched, and the
        chunks of many labellers have one length and are filtered side by side.
        """
        self._grid_rows = np.concatenate([self._grid_rows,
                                          rows[max(self._computed_to - first, 0):]])
        lo = self._chunk_start
        end = self._computed_to
        if not final:
            end = min(end, ready * self.l_seg + self._lookahead)
        return self._grid_rows[lo - self._grid_lo:end - self._grid_lo]

    def _apply(self, ready: int, features: np.ndarray, final: bool
               ) -> tuple[list[dict], bool]:
        """Label the ready windows from their filtered chunk (see `_chunk`): their
        events, and whether the primitive instances are to be looked at again."""
        lo = self._chunk_start
        events = []
        starts = np.arange(self.n_segments, ready) * self.l_seg - lo
        windows = np.stack([features[s : s + self.l_seg] for s in starts])
        labels, distances = self._assign(windows)
        # Windows that only lengthen the last run leave the collapsed labels, and so
        # every instance and which of them are closed, as they were.
        changed = final or not self.segment_labels or (labels != self.segment_labels[-1]).any()
        motion = None
        if self._motion_step is not None:
            motion = np.round(windows[:, ::self._motion_step, :], MOTION_DECIMALS)
            motion = motion.transpose(0, 2, 1)
        for i, (k, label, distance) in enumerate(zip(range(self.n_segments, ready), labels,
                                                     distances, strict=True)):
            start = k * self.l_seg
            event = {
                "type": "segment", "segment": k, "start": start, "end": start + self.l_seg,
                "t_start": self._t0 + start / self.fs,
                "t_end": self._t0 + (start + self.l_seg) / self.fs,
                "cluster": int(label), "distance": float(distance),
            }
            if motion is not None:
                event["motion"] = dict(zip(self.model.channels_, motion[i].tolist(),
                                           strict=True))
            events.append(event)
            self.segment_labels.append(int(label))
        self.n_segments = ready
        self._trim()
        return events, bool(changed)

    def _assign(self, windows):
        model = self.model
        labels, distances = assign(model.represent(windows), model.clusters_, model.m_sim_)
        return labels, np.where(np.isfinite(distances), distances, -1.0)

    @property
    def _computed_to(self) -> int:
        """Grid index of the first grid point not computed yet."""
        return self._grid_lo + len(self._grid_rows)

    @property
    def _chunk_start(self) -> int:
        """Grid index where the next window's filter context begins."""
        return max(self.n_segments * self.l_seg - self._context, 0)

    def _first_raw_needed(self, t: np.ndarray) -> int:
        """Index of the last raw sample at or before the first grid point not computed
        yet: everything before it has been turned into grid rows."""
        at = self._t0 + self._computed_to / self.fs
        return max(int(np.searchsorted(t, at, side="right")) - 1, 0)

    def _trim(self) -> None:
        # Keep the grid rows the next window's context needs, and the raw samples the
        # next grid points are interpolated from; nothing older.
        keep = self._chunk_start
        if keep > self._grid_lo:
            self._grid_rows = self._grid_rows[keep - self._grid_lo:]
            self._grid_lo = keep
        lo = self._first_raw_needed(self._parts[0][0])
        if lo:
            self._parts = [tuple(None if c is None else c[lo:] for c in self._parts[0])]

    @staticmethod
    def _instances(labellers, final: bool) -> list[list[dict]]:
        """The primitive events of each labeller: the instances of its unsettled labels,
        cut in one `MDSSB.primitive_spans` call per model (the labels of one labeller are
        cut alone either way, and the call's fixed cost is most of its time)."""
        labels = [np.asarray(lb.segment_labels[lb._settled:], dtype=np.int64)
                  for lb in labellers]
        spans: list = [[] for _ in labellers]
        by_model: dict[int, list[int]] = {}
        for k, labeller in enumerate(labellers):
            if labeller._library:
                by_model.setdefault(id(labeller.model), []).append(k)
        for members in by_model.values():
            found = labellers[members[0]].model.primitive_spans([labels[k] for k in members])
            for k, one in zip(members, found, strict=True):
                spans[k] = one
        return [labeller._primitive_events(one, labels[k], final) if labeller._library
                else [] for k, (labeller, one) in enumerate(zip(labellers, spans, strict=True))]

    def _primitive_events(self, spans: list[dict], labels: np.ndarray,
                          final: bool) -> list[dict]:
        """Report the closed instances among ``spans`` (`MDSSB.primitive_spans` of the
        unsettled ``labels``) and settle the windows that can start no instance again."""
        if final:
            closed = len(labels)
        else:
            # The last run may still grow, so an instance ending in it is not final yet.
            closed = len(labels)
            while closed > 0 and labels[closed - 1] == labels[-1]:
                closed -= 1
        events = []
        newest_end = 0
        for span in spans:
            first, last = span["start"] // self.l_seg, span["end"] // self.l_seg
            if last > closed:
                break
            start = (self._settled + first) * self.l_seg
            end = (self._settled + last) * self.l_seg
            primitive = self.model.primitives_[span["primitive"]]
            event = {
                "type": "primitive", "primitive": span["primitive"], "kind": primitive.kind,
                "name": primitive.name, "labels": list(primitive.labels), "start": start,
                "end": end,
                "t_start": self._t0 + start / self.fs, "t_end": self._t0 + end / self.fs,
            }
            events.append(event)
            self.primitives.append(event)
            newest_end = last
        # Windows before the newest reported instance, or too far back to begin an
        # instance that is still open, can never start one again.
        runs_start = self._run_starts(labels[:closed])
        stale = int(runs_start[-self._longest]) if len(runs_start) >= self._longest else 0
        self._settled += max(newest_end, stale if not final else len(labels))
        return events

    @staticmethod
    def _run_starts(labels: np.ndarray) -> np.ndarray:
        if len(labels) == 0:
            return np.zeros(0, dtype=np.int64)
        return np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
