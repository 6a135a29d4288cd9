"""What the primitives mean per tooth group: occurrence, prevalence, Fourier baseline.

All tables are plain dicts of lists so they serialise to JSON as they are; per-group
tables list the groups present in the data, in the order of :data:`mdssb.teeth.GROUPS`.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import gaussian_kde

from ._errors import InputError
from .teeth import GROUPS

__all__ = ["explained_samples", "occurrence", "prevalence", "fourier_baseline", "feedback"]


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


def occurrence(primitives, groups) -> dict:
    """For each primitive, the share of its instances found in each tooth group.

    Parameters
    ----------
    primitives : list of Primitive
    groups : sequence of str
        Tooth group of each extraction (indexed by ``Instance.extraction``).

    Returns
    -------
    dict
        ``groups``, ``primitives`` (ids), ``counts[p][g]`` and ``values[p][g]``
        (shares; a row sums to 1 unless the primitive has no instances).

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
    return {
        "groups": names,
        "primitives": [p.id for p in primitives],
        "counts": counts.tolist(),
        "values": values.tolist(),
    }


def prevalence(
    sample_labels, groups, n_primitives: int, *, n_bootstrap: int = 1000,
    confidence: float = 0.95, random_state=0,
) -> dict:
    """For each tooth group, the share of its samples each primitive explains.

    Rows need not sum to 1: the rest is unlabelled. Confidence intervals come from a
    percentile bootstrap over the group's extractions (resampled with replacement),
    because the recordings, not the samples, are the independent units.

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
    >>> table["n_extractions"], table["n_samples"]
    ([2, 1], [200, 100])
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
        "values": values,
        "ci_low": low,
        "ci_high": high,
        "n_extractions": n_ext,
        "n_samples": n_samp,
        "confidence": confidence,
        "n_bootstrap": n_bootstrap,
    }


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


# A primitive explaining less than this share, for the experts and for the student, is
# left out of the sentences (its numbers stay in the report).
_MENTION = 0.01

_VERBS = {
    "twist": ("twist", "twisted"),
    "rock": ("rock", "rocked"),
    "compound": ("combine rocking and twisting", "combined rocking and twisting"),
}


def feedback(explained, n_samples: int, primitives, expert_prevalence: dict, group: str,
             tooth_name: str | None = None) -> dict:
    """Compare a student's primitive use so far with the experts' for the same tooth group.

    Parameters
    ----------
    explained : sequence of int
        Samples of the student's recording each primitive explains so far.
    n_samples : int
        Samples recorded so far (the denominator, as in `prevalence`).
    primitives : list of Primitive
        The library the student is labelled with.
    expert_prevalence : dict
        The library's `prevalence` table.
    group : str
        The student's tooth group.
    tooth_name : str, optional
        Used in the sentences ("this upper right central incisor").

    Returns
    -------
    dict
        ``group``, ``primitives`` (ids), ``kinds``, ``student`` and ``experts`` (shares),
        ``sentences`` (one per primitive the experts or the student use for at least 1%
        of the time) and ``summary`` (the one where the student differs most).

    Examples
    --------
    >>> from mdssb import Primitive
    >>> from mdssb.analysis import feedback
    >>> library = [Primitive(0, (0, 1), kind="twist"), Primitive(1, (2, 3), kind="rock")]
    >>> experts = {"groups": ["incisor"], "values": [[0.4, 0.05]]}
    >>> report = feedback([100, 300], 1000, library, experts, "incisor",
    ...                   "upper right central incisor")
    >>> [round(s, 3) for s in report["student"]], report["experts"]
    ([0.1, 0.3], [0.4, 0.05])
    >>> print(report["summary"])  # doctest: +NORMALIZE_WHITESPACE
    The experts twist this upper right central incisor about its long axis for 40% of the
    time; you have so far twisted for 10%.
    """
    explained = np.asarray(explained, dtype=np.float64)
    if len(explained) != len(primitives):
        raise InputError("explained", f"{len(explained)} values for {len(primitives)} primitives")
    student = explained / max(int(n_samples), 1)
    if group in expert_prevalence["groups"]:
        experts = np.asarray(expert_prevalence["values"][expert_prevalence["groups"].index(group)])
    else:
        experts = np.full(len(primitives), np.nan)
    what = f"this {tooth_name}" if tooth_name else f"this {group}"
    sentences = []
    for p, s, e in zip(primitives, student, experts, strict=True):
        if s < _MENTION and not (e >= _MENTION):
            continue  # neither the experts nor the student use it: nothing to say
        verb, past = _VERBS.get(p.kind, (f"use primitive {p.id}", f"used primitive {p.id}"))
        if p.kind == "twist":
            verb, past = f"{verb} {what} about its long axis", f"{past}"
        else:
            verb = f"{verb} {what}"
        if np.isnan(e):
            sentences.append(f"You have {past} for {s:.0%} of the time so far "
                             f"(no expert recordings of a {group} to compare with).")
        else:
            sentences.append(f"The experts {verb} for {e:.0%} of the time; "
                             f"you have so far {past} for {s:.0%}.")
    mentioned = [k for k, (s, e) in enumerate(zip(student, experts, strict=True))
                 if s >= _MENTION or e >= _MENTION]
    if mentioned:
        gaps = np.nan_to_num(np.abs(experts - student), nan=-1.0)
        summary = sentences[mentioned.index(max(mentioned, key=lambda k: gaps[k]))]
    else:
        summary = "Neither you nor the experts have used a primitive of the library yet."
    return {
        "group": group,
        "primitives": [p.id for p in primitives],
        "kinds": [p.kind for p in primitives],
        "student": student.tolist(),
        "experts": [None if np.isnan(e) else float(e) for e in experts],
        "sentences": sentences,
        "summary": summary,
    }
