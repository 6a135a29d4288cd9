"""What the primitives mean per tooth group: occurrence, prevalence, Fourier baseline.

All tables are plain dicts of lists so they serialise to JSON as they are; per-group
tables list the groups present in the data, in the order of :data:`mdssb.teeth.GROUPS`.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import gaussian_kde

from ._errors import InputError
from ._primitive import movement_label
from .teeth import GROUPS

__all__ = [
    "MIN_EVIDENCE_S", "MOVEMENT_ORDER", "explained_samples", "occurrence", "prevalence",
    "prevalence_by_movement", "movements", "fourier_baseline", "feedback",
    "evidence_warnings", "movement_label",
]


def _groups_present(groups) -> list[str]:
    known = [g for g in GROUPS if g in set(groups)]
    extra = sorted(set(groups) - set(GROUPS))
    return known + extra


def _check_groups(groups, n: int) -> list[str]:
    groups = [str(g) for g in groups]
    if len(groups) != n:
        raise InputError("groups", f"{len(groups)} given for {n} extractions")
    return groups


def explained_samples(sample_labels, n_primitives: int) -> np.ndarray:
    """Samples each primitive explains in each extraction.

    Parameters
    ----------
    sample_labels : list of ndarray of int
        One label per sample: primitive id or -1 (as ``MDSSB.sample_labels_``).
    n_primitives : int

    Returns
    -------
    ndarray of int, shape (n_extractions, n_primitives)

    Examples
    --------
    >>> from mdssb.analysis import explained_samples
    >>> explained_samples([[0, 0, -1, 1], [1, 1, 1, -1]], n_primitives=2).tolist()
    [[2, 1], [0, 3]]
    """
    out = np.zeros((len(sample_labels), n_primitives), dtype=np.int64)
    for k, labels in enumerate(sample_labels):
        labels = np.asarray(labels)
        labels = labels[labels >= 0]
        out[k] = np.bincount(labels, minlength=n_primitives)[:n_primitives]
    return out


def occurrence(primitives, groups, sample_labels=None) -> dict:
    """For each primitive, the share of its instances found in each tooth group.

    Parameters
    ----------
    primitives : list of Primitive
    groups : sequence of str
        Tooth group of each extraction (indexed by ``Instance.extraction``).
    sample_labels : list of ndarray of int, optional
        Per-sample primitive ids (-1 unexplained) of each extraction: adds, per group,
        the share of its samples no primitive explains, so the table says how much of
        each group its instances leave out.

    Returns
    -------
    dict
        ``groups``, ``primitives`` (ids), ``counts[p][g]`` and ``values[p][g]``
        (shares; a row sums to 1 unless the primitive has no instances), and
        ``unexplained[g]`` with ``sample_labels``.

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb import Instance, Primitive
    >>> from mdssb.analysis import occurrence
    >>> twist = Primitive(0, (0, 1), [Instance(0, 0, 200), Instance(0, 300, 500),
    ...                              Instance(1, 0, 200)])
    >>> table = occurrence([twist], ["incisor", "molar"])
    >>> table["groups"], table["counts"], np.round(table["values"], 3).tolist()
    (['incisor', 'molar'], [[2, 1]], [[0.667, 0.333]])
    >>> labels = [[0] * 500 + [-1] * 500, [0] * 200 + [-1] * 800]
    >>> occurrence([twist], ["incisor", "molar"], labels)["unexplained"]
    [0.5, 0.8]
    """
    groups = [str(g) for g in groups]
    needed = 1 + max((i.extraction for p in primitives for i in p.instances), default=-1)
    if len(groups) < needed:
        raise InputError(
            "groups", f"{len(groups)} given, but instances refer to {needed} extractions"
        )
    names = _groups_present(groups)
    counts = np.zeros((len(primitives), len(names)), dtype=np.int64)
    for p, primitive in enumerate(primitives):
        for inst in primitive.instances:
            counts[p, names.index(groups[inst.extraction])] += 1
    totals = counts.sum(axis=1, keepdims=True)
    values = np.divide(counts, totals, out=np.zeros(counts.shape), where=totals > 0)
    out = {
        "groups": names,
        "primitives": [p.id for p in primitives],
        "counts": counts.tolist(),
        "values": values.tolist(),
    }
    if sample_labels is not None:
        labels = [np.asarray(s) for s in sample_labels]
        groups = _check_groups(groups, len(labels))
        out["unexplained"] = [
            float(sum(int((s < 0).sum()) for s, gk in zip(labels, groups, strict=True)
                      if gk == g)
                  / max(sum(len(s) for s, gk in zip(labels, groups, strict=True) if gk == g), 1))
            for g in names]
    return out


def prevalence(
    sample_labels, groups, n_primitives: int, *, n_bootstrap: int = 1000,
    confidence: float = 0.95, random_state=0,
) -> dict:
    """For each tooth group, the share of its samples each primitive explains.

    Rows need not sum to 1: the rest is unexplained (``unexplained``: the share of the
    group's samples no primitive explains, so a row and its unexplained share sum to 1).
    Confidence intervals come from a percentile bootstrap over the group's extractions
    (resampled with replacement), because the recordings, not the samples, are the
    independent units.

    Parameters
    ----------
    sample_labels : list of ndarray of int
        Per-sample primitive ids (-1 unlabelled), one array per extraction.
    groups : sequence of str
        Tooth group of each extraction.
    n_primitives : int
    n_bootstrap : int
        Bootstrap resamples; 0 gives intervals equal to the estimate.
    confidence : float
        Interval coverage, e.g. 0.95.
    random_state : int or numpy Generator

    Returns
    -------
    dict
        ``groups``, ``primitives``, ``values[g][p]``, ``ci_low[g][p]``, ``ci_high[g][p]``,
        ``unexplained[g]`` with ``unexplained_ci_low[g]`` and ``unexplained_ci_high[g]``,
        ``n_extractions[g]``, ``n_samples[g]``, ``confidence``, ``n_bootstrap``.

    Examples
    --------
    Two incisors and a molar, labelled with two primitives (-1: unexplained):

    >>> import numpy as np
    >>> from mdssb.analysis import prevalence
    >>> labels = [[0] * 60 + [-1] * 40, [0] * 20 + [1] * 80, [1] * 100]
    >>> table = prevalence(labels, ["incisor", "incisor", "molar"], 2, n_bootstrap=200)
    >>> table["groups"], np.round(table["values"], 2).tolist()
    (['incisor', 'molar'], [[0.4, 0.4], [0.0, 1.0]])
    >>> table["unexplained"], table["n_extractions"], table["n_samples"]
    ([0.2, 0.0], [2, 1], [200, 100])
    >>> low, high = np.array(table["ci_low"]), np.array(table["ci_high"])
    >>> bool((low <= np.array(table["values"])).all() and (np.array(table["values"]) <= high).all())
    True
    """
    if not 0 < confidence < 1:
        raise InputError("confidence", f"must lie in (0, 1), got {confidence!r}")
    if n_bootstrap < 0:
        raise InputError("n_bootstrap", f"must be >= 0, got {n_bootstrap!r}")
    groups = _check_groups(groups, len(sample_labels))
    names = _groups_present(groups)
    explained = explained_samples(sample_labels, n_primitives).astype(np.float64)
    totals = np.array([len(s) for s in sample_labels], dtype=np.float64)
    # The unexplained samples as one more column, so their share gets its interval from
    # the same resamples.
    explained = np.column_stack([explained, totals - explained.sum(axis=1)])
    rng = np.random.default_rng(random_state)
    alpha = (1 - confidence) / 2
    values, low, high, n_ext, n_samp = [], [], [], [], []
    for name in names:
        idx = np.array([k for k, g in enumerate(groups) if g == name])
        num, den = explained[idx], totals[idx]
        estimate = num.sum(axis=0) / max(den.sum(), 1.0)
        if n_bootstrap:
            pick = rng.integers(0, len(idx), (n_bootstrap, len(idx)))
            ratio = num[pick].sum(axis=1) / np.maximum(den[pick].sum(axis=1), 1.0)[:, None]
            lo, hi = np.quantile(ratio, [alpha, 1 - alpha], axis=0)
        else:
            lo = hi = estimate
        values.append(estimate.tolist())
        low.append(np.asarray(lo).tolist())
        high.append(np.asarray(hi).tolist())
        n_ext.append(len(idx))
        n_samp.append(int(den.sum()))
    return {
        "groups": names,
        "primitives": list(range(n_primitives)),
        "values": [row[:-1] for row in values],
        "ci_low": [row[:-1] for row in low],
        "ci_high": [row[:-1] for row in high],
        "unexplained": [row[-1] for row in values],
        "unexplained_ci_low": [row[-1] for row in low],
        "unexplained_ci_high": [row[-1] for row in high],
        "n_extractions": n_ext,
        "n_samples": n_samp,
        "confidence": confidence,
        "n_bootstrap": n_bootstrap,
    }


#: Fewer extractions than this make a library tentative (a handful: one odd recording
#: moves every share by a fifth or more).
MIN_EXTRACTIONS = 5
#: A tooth group with fewer extractions than this has shares of little weight.
MIN_GROUP_EXTRACTIONS = 3
#: A primitive with fewer instances than this may be one surgeon's habit.
MIN_INSTANCES = 5


def evidence_warnings(groups, primitives, table: dict | None = None) -> list[dict]:
    """Where a library's evidence is thin, in words a teacher can act on.

    Parameters
    ----------
    groups : sequence of str
        Tooth group of each extraction of the library.
    primitives : list of Primitive
    table : dict, optional
        The library's `prevalence` table: shares whose interval is wider than the share
        itself are named.

    Returns
    -------
    list of dict
        ``code`` (``"few_extractions"``, ``"one_group"``, ``"few_in_group"``,
        ``"few_instances"``, ``"wide_interval"``), ``message`` and what it is about
        (``group`` and/or ``primitive`` where it applies), in that order.

    Examples
    --------
    >>> from mdssb import Instance, Primitive
    >>> from mdssb.analysis import evidence_warnings
    >>> twist = Primitive(0, (0, 1), [Instance(0, 0, 200)], kind="twist", name="twist 1")
    >>> for w in evidence_warnings(["incisor", "incisor"], [twist]):
    ...     print(w["code"], "|", w["message"])  # doctest: +NORMALIZE_WHITESPACE
    few_extractions | The library has only 2 recordings; its primitives and shares are
    tentative below 5.
    one_group | All recordings are of incisors: the library cannot compare tooth groups.
    few_in_group | Only 2 recordings of incisors: their shares are tentative.
    few_instances | twist 1 has only 1 instance: it may be one operator's habit.
    """
    groups = [str(g) for g in groups]
    out = []
    n = len(groups)
    if n < MIN_EXTRACTIONS:
        out.append({"code": "few_extractions",
                    "message": f"The library has only {n} recording{'s' * (n != 1)}; its "
                               f"primitives and shares are tentative below {MIN_EXTRACTIONS}."})
    present = _groups_present(groups)
    if len(present) == 1:
        out.append({"code": "one_group", "group": present[0],
                    "message": f"All recordings are of {present[0]}s: the library cannot "
                               "compare tooth groups."})
    for g in present:
        k = groups.count(g)
        if k < MIN_GROUP_EXTRACTIONS:
            out.append({"code": "few_in_group", "group": g,
                        "message": f"Only {k} recording{'s' * (k != 1)} of {g}s: their "
                                   "shares are tentative."})
    for p in primitives:
        k = len(p.instances)
        if k < MIN_INSTANCES:
            out.append({"code": "few_instances", "primitive": p.id,
                        "message": f"{p.name or p.id} has only {k} instance{'s' * (k != 1)}: "
                                   "it may be one operator's habit."})
    if table:
        for i, g in enumerate(table["groups"]):
            for j, value in enumerate(table["values"][i]):
                low, high = table["ci_low"][i][j], table["ci_high"][i][j]
                if value >= _MENTION and high - low > value:
                    name = primitives[j].name if j < len(primitives) else str(j)
                    out.append({"code": "wide_interval", "group": g, "primitive": j,
                                "message": f"In {g}s, {name} explains {_percent(value)} of "
                                           f"the motion, but anywhere in {_range(low, high)}: "
                                           "more recordings would narrow it."})
    return out


def _spectrum(x: np.ndarray, fs: float, threshold: float):
    x = x - x.mean()
    amplitude = np.abs(np.fft.rfft(x)) * 2.0 / max(len(x), 1)
    freq = np.fft.rfftfreq(len(x), 1.0 / fs)
    # Drop the zero bin: after removing the mean it only holds round-off, and a
    # "frequency" of a constant is not a movement.
    amplitude, freq = amplitude[1:], freq[1:]
    if amplitude.size == 0 or amplitude.max() <= 0:
        return freq[:0], amplitude[:0]
    keep = amplitude >= threshold * amplitude.max()
    return freq[keep], amplitude[keep]


def _weighted_density(freq, weight, grid):
    if len(np.unique(freq)) < 2:
        # One frequency: a KDE has no spread to estimate; a narrow bump stands in.
        width = (grid[-1] - grid[0]) / 100 or 1.0
        centre = freq[0] if len(freq) else grid[0]
        bump = np.exp(-0.5 * ((grid - centre) / width) ** 2)
        return bump / (bump.sum() * (grid[1] - grid[0]) if len(grid) > 1 else 1.0)
    return gaussian_kde(freq, weights=weight)(grid)


def fourier_baseline(
    features, groups, channels, *, fs: float = 100.0, threshold: float = 0.05,
    n_grid: int = 200, max_hz: float | None = None,
) -> dict:
    """The study's Fourier + KDE baseline.

    Per extraction and channel, the amplitude spectrum of the mean-removed signal;
    components below ``threshold`` of that spectrum's maximum are dropped; per tooth
    group and channel, an amplitude-weighted Gaussian kernel density over frequency.

    Parameters
    ----------
    features : list of ndarray, shape (T_k, D)
    groups : sequence of str
    channels : sequence of str
    fs : float
    threshold : float
        Relative amplitude below which components are dropped (0.05 in the study).
    n_grid : int
        Points of the frequency grid.
    max_hz : float, optional
        Top of the grid; default 1.5 x the 99th percentile of the kept frequencies.

    Returns
    -------
    dict
        ``groups``, ``channels``, ``frequency_hz``, ``frequency_rad_s`` (the grid),
        ``density[g][c]`` (integrates to 1 over Hz), ``magnitude[g][c]`` (density scaled
        by the mean kept amplitude per extraction), ``peak_hz[g][c]``, ``peak_rad_s[g][c]``
        and ``n_components[g][c]``.

    Examples
    --------
    Two incisors twisted at 0.5 Hz about ``rz``, still about the other axes:

    >>> import numpy as np
    >>> from mdssb.analysis import fourier_baseline
    >>> t = np.arange(1000) / 100
    >>> twist = np.column_stack([0 * t, 0 * t, 0.2 * np.sin(2 * np.pi * 0.5 * t)])
    >>> table = fourier_baseline([twist, twist], ["incisor", "incisor"], ["rx", "ry", "rz"])
    >>> round(table["peak_hz"][0][2], 1), table["n_components"][0]
    (0.5, [0, 0, 2])
    """
    groups = _check_groups(groups, len(features))
    channels = [str(c) for c in channels]
    names = _groups_present(groups)
    kept: dict[tuple[str, int], list[tuple[np.ndarray, np.ndarray]]] = {}
    for x, g in zip(features, groups, strict=True):
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(channels):
            raise InputError("features", f"expected (T, {len(channels)}) arrays, got {x.shape}")
        for c in range(len(channels)):
            kept.setdefault((g, c), []).append(_spectrum(x[:, c], fs, threshold))
    all_freq = np.concatenate([f for parts in kept.values() for f, _ in parts] or [np.zeros(0)])
    if max_hz is None:
        max_hz = 1.5 * float(np.percentile(all_freq, 99)) if all_freq.size else fs / 2
    max_hz = min(max(max_hz, 1e-3), fs / 2)
    grid = np.linspace(0.0, max_hz, n_grid)
    density, magnitude, peak, count = [], [], [], []
    for g in names:
        rows = [[], [], [], []]
        for c in range(len(channels)):
            parts = kept.get((g, c), [])
            freq = np.concatenate([f for f, _ in parts]) if parts else np.zeros(0)
            amp = np.concatenate([a for _, a in parts]) if parts else np.zeros(0)
            if freq.size == 0:
                dens = np.zeros_like(grid)
            else:
                dens = _weighted_density(freq, amp, grid)
            scale = amp.sum() / max(len(parts), 1)
            rows[0].append(dens.tolist())
            rows[1].append((dens * scale).tolist())
            rows[2].append(float(grid[int(np.argmax(dens))]) if freq.size else None)
            rows[3].append(int(freq.size))
        density.append(rows[0])
        magnitude.append(rows[1])
        peak.append(rows[2])
        count.append(rows[3])
    return {
        "groups": names,
        "channels": channels,
        "frequency_hz": grid.tolist(),
        "frequency_rad_s": (2 * np.pi * grid).tolist(),
        "density": density,
        "magnitude": magnitude,
        "peak_hz": peak,
        "peak_rad_s": [[None if p is None else 2 * np.pi * p for p in row] for row in peak],
        "n_components": count,
    }


# -- movements: the primitives of one kind together --------------------------------------

#: Movement kinds (`Primitive.kind`) in the order the tables list them.
MOVEMENT_ORDER = ("twist", "rock", "compound", "translation", "force", "torque")

# What a teacher calls each kind: (noun phrase, present, past). The tooth frame's z is
# the long axis; rocking is rotation about the two axes across it (mesio-distal x tips
# the crown buccally or lingually, y mesially or distally).
_WORDS = {
    "twist": ("twisting about the long axis", "twist", "twisted"),
    "rock": ("rocking across the long axis", "rock", "rocked"),
    "compound": ("rocking and twisting at once", "rock and twist at once",
                 "rocked and twisted at once"),
    "translation": ("moving the tooth along its axes", "move the tooth along its axes",
                    "moved the tooth along its axes"),
    "force": ("pushing or pulling", "push or pull", "pushed or pulled"),
    "torque": ("turning against the socket", "turn against the socket",
               "turned against the socket"),
}
# Table I's movement words (`mdssb.teeth.MOVEMENTS`) as primitive kinds.
_RECOMMENDED_KIND = {"twist": "twist", "rock": "rock", "rock+twist": "compound"}

#: Seconds of labelled motion before feedback compares the student with the experts:
#: ten one-second windows, so one stray window moves a share by at most 10%.
MIN_EVIDENCE_S = 10.0

# A movement under this share on both sides is left out of the sentences (its numbers
# stay in the report).
_MENTION = 0.01


def movements(kinds) -> list[str]:
    """The movement kinds present among ``kinds``, each once, in `MOVEMENT_ORDER`.

    Examples
    --------
    >>> from mdssb.analysis import movements
    >>> movements(["rock", "twist", "rock"])
    ['twist', 'rock']
    """
    present = set(kinds)
    return [k for k in MOVEMENT_ORDER if k in present] + sorted(present - set(MOVEMENT_ORDER))


def prevalence_by_movement(sample_labels, groups, kinds, **kwargs) -> dict:
    """`prevalence` with the primitives of one kind taken together, per tooth group.

    Two twisting primitives make one "twist" column: the share of the group's samples
    that any twisting primitive explains, with its own bootstrap interval (an interval
    of a sum is not the sum of the intervals).

    Parameters
    ----------
    sample_labels : list of ndarray of int
        Per-sample primitive ids (-1 unexplained), one array per extraction.
    groups : sequence of str
        Tooth group of each extraction.
    kinds : sequence of str
        Kind of each primitive (``Primitive.kind``), by id.
    **kwargs
        ``n_bootstrap``, ``confidence`` and ``random_state`` of `prevalence`.

    Returns
    -------
    dict
        As `prevalence`, with ``movements`` (the kinds, see `movements`) in place of
        ``primitives``: ``values[g][m]`` and its interval, and ``unexplained[g]``.

    Examples
    --------
    >>> from mdssb.analysis import prevalence_by_movement
    >>> labels = [[0] * 30 + [1] * 30 + [-1] * 40, [2] * 100]
    >>> table = prevalence_by_movement(labels, ["incisor", "molar"], ["twist", "twist", "rock"],
    ...                                n_bootstrap=0)
    >>> table["movements"], table["values"], table["unexplained"]
    (['twist', 'rock'], [[0.6, 0.0], [0.0, 1.0]], [0.4, 0.0])
    """
    kinds = [str(k) for k in kinds]
    names = movements(kinds)
    # Index -1 of the lookup is the unexplained label, which stays -1.
    lookup = np.array([names.index(k) for k in kinds] + [-1], dtype=np.int64)
    mapped = []
    for k, labels in enumerate(sample_labels):
        labels = np.asarray(labels, dtype=np.int64)
        if labels.size and labels.max() >= len(kinds):
            raise InputError(f"sample_labels[{k}]",
                             f"primitive {int(labels.max())} has no kind ({len(kinds)} given)")
        mapped.append(lookup[labels])
    table = prevalence(mapped, groups, len(names), **kwargs)
    del table["primitives"]
    return {"movements": names, **table}


def _percent(x: float) -> str:
    return f"{_whole_percent(x)}%"


def _whole_percent(x: float) -> int:
    return int(round(100 * x))


def _range(low: float, high: float) -> str:
    low, high = _whole_percent(low), _whole_percent(high)
    return f"{low}%" if low == high else f"{low}-{high}%"


def _assess(student: float, experts: dict | None) -> str | None:
    """less, as much or more, on the whole percentages a sentence prints, so that the
    word never contradicts the numbers beside it; None without a comparison."""
    if experts is None or experts.get("too_few"):
        return None
    share = _whole_percent(student)
    if share < _whole_percent(experts["ci_low"]):
        return "less"
    if share > _whole_percent(experts["ci_high"]):
        return "more"
    return "as much"


_VERDICT = {"less": "less than", "more": "more than", "as much": "as much as"}
_LEAD = {"less": "less {} than", "more": "more {} than", "as much": "as much {} as"}


def _comparison(kind: str, share: float, experts: dict | None, assessment: str | None,
                before: str | None, final: bool) -> str:
    """One sentence: the share of the student's motion that matched a movement, against
    the experts'."""
    noun = _WORDS.get(kind, (f"{kind} movements",))[0]
    matched = f"{_percent(share)} of your motion {'matched' if final else 'matches'} {noun}"
    if experts is None:
        return matched + " (no expert recordings of this tooth group to compare with)."
    theirs = _range(experts["ci_low"], experts["ci_high"])
    if assessment is None:  # too few expert recordings for a verdict
        n = experts["n_extractions"]
        return (f"{matched}; the experts' {theirs}, from only {n} recording"
                f"{'s' if n != 1 else ''} of this tooth group: too few to compare.")
    if final or before is None:
        return f"{matched}, {_VERDICT[assessment]} the experts' {theirs}."
    lead = ("Still " if before == assessment else "Now ") + _LEAD[assessment].format(noun)
    return f"{lead} the experts: {_percent(share)} of your motion, theirs {theirs}."


def feedback(explained, n_samples: int, primitives, experts: dict, tooth, *, fs: float = 100.0,
             final: bool = False, previous: dict | None = None) -> dict:
    """What a student did, movement by movement, against the experts for the same tooth.

    Every number is a share of *motion*: of the samples labelled so far (whole windows),
    the share that primitive instances of one kind explain, all primitives of that kind
    together. The experts' share is the same over the library's recordings of the tooth
    group (`prevalence_by_movement`), with its bootstrap interval; the student's share
    is "as much as the experts" inside that interval, "less" or "more" outside it. The
    unexplained share is what no primitive explains, on both sides.

    Parameters
    ----------
    explained : sequence of int
        Samples of the student's recording each primitive explains so far.
    n_samples : int
        Samples labelled so far (the denominator).
    primitives : list of Primitive
        The library the student is labelled with.
    experts : dict
        The library's `prevalence_by_movement` table.
    tooth : int or str or Tooth
        The tooth extracted (its group, name and Table I's recommended movement).
    fs : float
        Sample rate, for the seconds of motion.
    final : bool
        The session has ended: sentences in the past tense, and a summary of all.
    previous : dict, optional
        The last report of the same session: a movement whose comparison did not change
        is worded "still ...", one that changed "now ...", so no sentence repeats.

    Returns
    -------
    dict
        ``tooth``, ``group``, ``recommended`` (a kind), ``seconds``, ``evidence``
        (enough seconds to compare: `MIN_EVIDENCE_S`), ``final``, ``movements``,
        ``student`` and ``experts`` (per movement: a share; the experts' as ``value``,
        ``ci_low``, ``ci_high`` and ``n_extractions``, None without expert recordings),
        ``assessment`` (per movement: ``"less"``, ``"as much"``, ``"more"`` or None),
        ``unexplained`` (``student``, ``experts``), ``sentences``, ``summary`` and ``new``
        (True when what it says changed since ``previous``: the first report, the first
        with evidence, a movement's comparison turned, or the final one; a display shows
        the new ones and may skip the rest, whose numbers only moved).

    Examples
    --------
    >>> from mdssb import Primitive
    >>> from mdssb.analysis import feedback
    >>> library = [Primitive(0, (0, 1), kind="twist"), Primitive(1, (2, 3), kind="twist")]
    >>> experts = {"groups": ["incisor"], "movements": ["twist"], "values": [[0.5]],
    ...            "ci_low": [[0.4]], "ci_high": [[0.6]], "unexplained": [0.5],
    ...            "n_extractions": [12]}
    >>> report = feedback([600, 400], 4000, library, experts, 11)
    >>> report["student"], report["assessment"]
    ({'twist': 0.25}, {'twist': 'less'})
    >>> for sentence in report["sentences"]:  # doctest: +NORMALIZE_WHITESPACE
    ...     print(sentence)
    For this upper right central incisor the recommended movement is twisting about the
    long axis.
    25% of your motion matches twisting about the long axis, less than the experts'
    40-60%.
    75% of your motion matches no movement of the library (experts: 50%).
    >>> print(feedback([600, 400], 4000, library, experts, 11, final=True)["summary"])
    ... # doctest: +NORMALIZE_WHITESPACE
    40 s of motion were labelled. 25% of your motion matched twisting about the long axis,
    less than the experts' 40-60%. 75% of your motion matched no movement of the library
    (experts: 50%).
    """
    from .teeth import Tooth
    from .teeth import tooth as tooth_of

    explained = np.asarray(explained, dtype=np.float64)
    if len(explained) != len(primitives):
        raise InputError("explained", f"{len(explained)} values for {len(primitives)} primitives")
    if not isinstance(tooth, Tooth):
        tooth = tooth_of(tooth)
    n_samples = max(int(n_samples), 0)
    if (explained < 0).any() or explained.sum() > n_samples:
        raise InputError("explained", f"{explained.sum():g} explained samples of {n_samples} "
                                      "labelled: each must be >= 0 and together at most "
                                      "n_samples")
    seconds = n_samples / fs
    recommended = _RECOMMENDED_KIND.get(tooth.movement, tooth.movement)
    kinds = [p.kind for p in primitives]
    # Only what the library can recognise is compared: a recommended kind it has no
    # primitive of is said to be missing, never scored as 0% on both sides.
    names = movements(kinds)
    student = {k: float(sum(e for e, kind in zip(explained, kinds, strict=True) if kind == k)
                        / max(n_samples, 1)) for k in names}
    unexplained_student = 1.0 - sum(student.values()) if n_samples else None
    table_names = experts.get("movements", [])
    row = (experts["groups"].index(tooth.group) if tooth.group in experts.get("groups", [])
           else None)
    expert = {}
    for k in names:
        if row is None:
            expert[k] = None
        elif k in table_names:
            m = table_names.index(k)
            expert[k] = {"value": experts["values"][row][m],
                         "ci_low": experts["ci_low"][row][m],
                         "ci_high": experts["ci_high"][row][m],
                         "n_extractions": experts["n_extractions"][row]}
        else:  # a table made without this kind's primitives: the experts' share is 0
            expert[k] = {"value": 0.0, "ci_low": 0.0, "ci_high": 0.0,
                         "n_extractions": experts["n_extractions"][row]}
        if expert[k] is not None:
            expert[k]["too_few"] = expert[k]["n_extractions"] < MIN_GROUP_EXTRACTIONS
    unexplained_experts = experts["unexplained"][row] if row is not None else None
    evidence = seconds >= MIN_EVIDENCE_S
    assessment = {k: _assess(student[k], expert[k]) if evidence else None for k in names}
    before = (previous or {}).get("assessment") or {} if (previous or {}).get("evidence") else {}

    where = f"this {tooth.name}"
    noun = _WORDS[recommended][0] if recommended in _WORDS else recommended
    if recommended == "rock":
        noun = f"rocking ({tooth.direction})"
    elif recommended == "compound":
        noun = f"rocking ({tooth.direction}) combined with twisting"
    advice = f"For {where} the recommended movement is {noun}."
    if recommended not in names:
        advice += " The library has no primitive of it, so it is not compared."
    sentences = []
    if not evidence:
        if final:
            summary = ("The session ended before any motion was labelled." if not n_samples else
                       f"The session was too short to compare with the experts: {seconds:.0f} s "
                       f"of motion, at least {MIN_EVIDENCE_S:.0f} s are needed.")
        else:
            summary = (f"Keep going: feedback starts after {MIN_EVIDENCE_S:.0f} s of motion "
                       f"({seconds:.0f} s so far).")
        sentences = [advice, summary]
    else:
        mentioned = [k for k in names if k == recommended or student[k] >= _MENTION
                     or (expert[k] is not None and expert[k]["value"] >= _MENTION)]
        compared = {k: _comparison(k, student[k], expert[k], assessment[k], before.get(k),
                                   final) for k in mentioned}
        rest = ("matched" if final else "matches") + " no movement of the library"
        unexplained = f"{_percent(unexplained_student)} of your motion {rest}"
        if unexplained_experts is not None:
            low = (experts.get("unexplained_ci_low") or [None] * (row + 1))[row]
            high = (experts.get("unexplained_ci_high") or [None] * (row + 1))[row]
            unexplained += (f" (experts: {_percent(unexplained_experts)})" if low is None
                            else f" (experts: {_range(low, high)})")
        sentences = [advice, *compared.values(), unexplained + "."]
        if final:
            summary = " ".join([f"{seconds:.0f} s of motion were labelled.",
                                *compared.values(), unexplained + "."])
        else:
            # The movement furthest outside the experts' interval, the recommended one
            # first among equals; else the recommended one.
            def gap(k):
                e = expert[k]
                if assessment[k] is None:
                    return -1.0
                if assessment[k] == "as much":
                    return 0.0
                return max(e["ci_low"] - student[k], student[k] - e["ci_high"])
            worst = max(mentioned, key=lambda k: (gap(k), k == recommended), default=None)
            fallback = recommended if recommended in compared else worst
            summary = (compared[worst if worst is not None and gap(worst) > 0 else fallback]
                       if compared else unexplained + ".")
    new = (previous is None or final or evidence != bool(previous.get("evidence"))
           or assessment != previous.get("assessment"))
    return {
        "tooth": tooth.fdi,
        "group": tooth.group,
        "recommended": recommended,
        "seconds": seconds,
        "evidence": evidence,
        "final": bool(final),
        "movements": names,
        "student": student,
        "experts": expert,
        "assessment": assessment,
        "unexplained": {"student": unexplained_student, "experts": unexplained_experts},
        "sentences": sentences,
        "summary": summary,
        "new": bool(new),
    }
