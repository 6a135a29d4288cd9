import json

import numpy as np
import pytest

from mdssb import Instance, Primitive, analysis


def test_occurrence_shares_instances_per_group():
    prims = [Primitive(0, (0, 1), [Instance(0, 0, 200), Instance(1, 0, 200), Instance(1, 200, 400),
                                   Instance(2, 0, 200)]),
             Primitive(1, (2, 3), [])]
    table = analysis.occurrence(prims, ["molar", "incisor", "incisor"])
    assert table["groups"] == ["incisor", "molar"]  # the order of mdssb.teeth.GROUPS
    assert table["counts"] == [[3, 1], [0, 0]]
    assert table["values"][0] == pytest.approx([0.75, 0.25])
    assert table["values"][1] == [0.0, 0.0]


def test_prevalence_is_the_share_of_group_samples():
    labels = [np.array([0] * 30 + [-1] * 70), np.array([1] * 50 + [0] * 50),
              np.array([0] * 100 + [-1] * 100)]
    table = analysis.prevalence(labels, ["incisor", "incisor", "molar"], 2, n_bootstrap=500)
    assert table["groups"] == ["incisor", "molar"]
    np.testing.assert_allclose(table["values"], [[80 / 200, 50 / 200], [0.5, 0.0]])
    low, high = np.array(table["ci_low"]), np.array(table["ci_high"])
    assert (low <= np.array(table["values"]) + 1e-12).all()
    assert (high >= np.array(table["values"]) - 1e-12).all()
    # One molar extraction: resampling it cannot move the estimate.
    assert low[1, 0] == high[1, 0] == 0.5
    # Two incisors explaining 30% and 50%: resamples give 0.3, 0.4 or 0.5.
    assert (low[0, 0], high[0, 0]) == pytest.approx((0.3, 0.5))
    assert table["n_extractions"] == [2, 1] and table["n_samples"] == [200, 200]
    json.dumps(table)


def test_prevalence_intervals_narrow_with_more_extractions():
    rng = np.random.default_rng(0)

    def width(n):
        labels = [np.where(rng.random(100) < rng.uniform(0.2, 0.6), 0, -1) for _ in range(n)]
        t = analysis.prevalence(labels, ["canine"] * n, 1, n_bootstrap=400, random_state=1)
        return t["ci_high"][0][0] - t["ci_low"][0][0]

    assert width(80) < width(5)


def test_prevalence_validates_its_arguments():
    with pytest.raises(ValueError, match="groups"):
        analysis.prevalence([np.zeros(3, int)], ["molar", "molar"], 1)
    with pytest.raises(ValueError, match="confidence"):
        analysis.prevalence([np.zeros(3, int)], ["molar"], 1, confidence=1.5)


def test_fourier_baseline_finds_the_movement_frequency():
    t = np.arange(6000) / 100.0
    def wave(a, f):
        return a * np.sin(2 * np.pi * f * t)

    slow = np.column_stack([wave(0.01, 0.2), 0 * t, wave(0.2, 0.5)])
    fast = np.column_stack([wave(0.1, 0.8), 0 * t, wave(0.01, 0.1)])
    table = analysis.fourier_baseline([slow, slow, fast], ["incisor", "incisor", "molar"],
                                      ["rx", "ry", "rz"], max_hz=2.0)
    g = table["groups"]
    assert g == ["incisor", "molar"]
    assert table["peak_hz"][g.index("incisor")][2] == pytest.approx(0.5, abs=0.03)
    assert table["peak_hz"][g.index("molar")][0] == pytest.approx(0.8, abs=0.03)
    assert table["peak_rad_s"][0][2] == pytest.approx(2 * np.pi * table["peak_hz"][0][2])
    # A flat channel has no components and no peak.
    assert table["n_components"][0][1] == 0 and table["peak_hz"][0][1] is None
    hz = np.array(table["frequency_hz"])
    dens = np.array(table["density"][0][2])
    assert np.trapezoid(dens, hz) == pytest.approx(1.0, abs=0.05)
    np.testing.assert_allclose(table["frequency_rad_s"], 2 * np.pi * hz)
    json.dumps(table)


def test_fourier_threshold_drops_small_components():
    t = np.arange(2000) / 100.0
    x = (np.sin(2 * np.pi * 0.5 * t) + 0.03 * np.sin(2 * np.pi * 1.5 * t))[:, None]
    strict = analysis.fourier_baseline([x], ["molar"], ["rx"], threshold=0.05)
    loose = analysis.fourier_baseline([x], ["molar"], ["rx"], threshold=0.01)
    assert strict["n_components"][0][0] < loose["n_components"][0][0]


def test_occurrence_refuses_too_few_groups():
    prims = [Primitive(0, (0, 1), [Instance(3, 0, 200)])]
    with pytest.raises(ValueError, match="groups"):
        analysis.occurrence(prims, ["molar"])
