"""Feedback by movement, checked against hand-computed cases (docs/algorithm.md)."""

import re

import numpy as np
import pytest

from mdssb import Instance, Primitive, analysis

TWO_TWISTS = [Primitive(0, (0, 1), kind="twist", name="twist 1"),
              Primitive(1, (2, 3), kind="twist", name="twist 2"),
              Primitive(2, (4, 5), kind="rock", name="rock 1")]
# Incisors: twist 50% [40-60%], rock 5% [2-8%], 45% unexplained, from 12 recordings.
EXPERTS = {"groups": ["incisor", "molar"], "movements": ["twist", "rock"],
           "values": [[0.5, 0.05], [0.0, 0.7]], "ci_low": [[0.4, 0.02], [0.0, 0.6]],
           "ci_high": [[0.6, 0.08], [0.0, 0.8]], "unexplained": [0.45, 0.3],
           "n_extractions": [12, 9]}


def test_two_primitives_of_one_kind_are_one_movement():
    # 40 s: twist 1 explains 6 s, twist 2 4 s, rock 1 2 s -> twist 25%, rock 5%, 70% none.
    report = analysis.feedback([600, 400, 200], 4000, TWO_TWISTS, EXPERTS, 11)
    assert report["student"] == {"twist": 0.25, "rock": 0.05}
    assert report["unexplained"] == {"student": pytest.approx(0.7), "experts": 0.45}
    assert report["assessment"] == {"twist": "less", "rock": "as much"}
    assert report["evidence"] and report["new"] and report["seconds"] == 40.0
    assert report["sentences"] == [
        "For this upper right central incisor the recommended movement is twisting about "
        "the long axis.",
        "25% of your motion matches twisting about the long axis, less than the experts' "
        "40-60%.",
        "5% of your motion matches rocking across the long axis, as much as the experts' "
        "2-8%.",
        "70% of your motion matches no movement of the library (experts: 45%).",
    ]
    # The headline is the movement furthest outside the experts' interval.
    assert report["summary"] == report["sentences"][1]


def test_a_session_with_no_samples_says_so_and_nothing_else():
    waiting = analysis.feedback([0, 0, 0], 0, TWO_TWISTS, EXPERTS, 11)
    assert not waiting["evidence"] and waiting["assessment"] == {"twist": None, "rock": None}
    assert waiting["unexplained"]["student"] is None
    assert waiting["summary"] == "Keep going: feedback starts after 10 s of motion (0 s so far)."
    ended = analysis.feedback([0, 0, 0], 0, TWO_TWISTS, EXPERTS, 11, final=True)
    assert ended["summary"] == "The session ended before any motion was labelled."
    short = analysis.feedback([300, 0, 0], 500, TWO_TWISTS, EXPERTS, 11, final=True)
    assert short["summary"] == ("The session was too short to compare with the experts: 5 s "
                                "of motion, at least 10 s are needed.")
    assert short["student"]["twist"] == 0.6  # the numbers are there, the verdict is not


def test_wording_follows_the_session_and_never_repeats_a_verdict():
    first = analysis.feedback([600, 400, 200], 4000, TWO_TWISTS, EXPERTS, 11)
    still = analysis.feedback([900, 400, 250], 5000, TWO_TWISTS, EXPERTS, 11, previous=first)
    assert still["summary"] == ("Still less twisting about the long axis than the experts: "
                                "26% of your motion, theirs 40-60%.")
    assert not still["new"]  # the verdict held: only the numbers moved
    now = analysis.feedback([2000, 900, 300], 6000, TWO_TWISTS, EXPERTS, 11, previous=still)
    assert now["assessment"]["twist"] == "as much" and now["new"]
    assert now["summary"] == ("Now as much twisting about the long axis as the experts: "
                              "48% of your motion, theirs 40-60%.")
    # A verdict that held once more reads "still" again, but the first evidence is new.
    waiting = analysis.feedback([100, 0, 0], 500, TWO_TWISTS, EXPERTS, 11)
    after = analysis.feedback([600, 400, 200], 4000, TWO_TWISTS, EXPERTS, 11, previous=waiting)
    assert after["new"] and after["summary"].startswith("25% of your motion matches twisting")


def test_the_final_summary_is_in_the_past_tense():
    report = analysis.feedback([600, 400, 200], 4000, TWO_TWISTS, EXPERTS, 11, final=True)
    assert report["final"] and report["new"]
    assert report["summary"] == (
        "40 s of motion were labelled. 25% of your motion matched twisting about the long "
        "axis, less than the experts' 40-60%. 5% of your motion matched rocking across the "
        "long axis, as much as the experts' 2-8%. 70% of your motion matched no movement of "
        "the library (experts: 45%).")
    assert "so far" not in " ".join(report["sentences"])


def test_the_recommendation_comes_from_the_tooth_table():
    molar = analysis.feedback([0, 0, 2800], 4000, TWO_TWISTS, EXPERTS, 36)
    assert molar["recommended"] == "rock" and molar["group"] == "molar"
    assert molar["sentences"][0] == ("For this lower left first molar the recommended "
                                     "movement is rocking (mostly lingual).")
    canine = analysis.feedback([0, 0, 2800], 4000, TWO_TWISTS, EXPERTS, 13)
    assert canine["recommended"] == "compound"
    assert "rocking (buccal/palatal) combined with twisting" in canine["sentences"][0]
    # No expert recordings of canines: said so, no verdict.
    assert canine["experts"]["rock"] is None and canine["assessment"]["rock"] is None
    assert "no expert recordings of this tooth group" in canine["sentences"][1]
    # The library has no primitive of the recommended kind: said, never scored as 0%.
    assert "compound" not in canine["movements"] and "compound" not in canine["assessment"]
    assert canine["sentences"][0].endswith("The library has no primitive of it, so it is "
                                           "not compared.")
    assert not re.search(r"(?<![\d.])0%", " ".join(canine["sentences"]) + canine["summary"])


def test_a_recommended_kind_the_library_lacks_never_heads_the_summary():
    # Canine experts: twist 13% [4-20%], rock 23% [4-36%]; the student inside both.
    experts = {"groups": ["canine"], "movements": ["twist", "rock"],
               "values": [[0.13, 0.23]], "ci_low": [[0.04, 0.04]],
               "ci_high": [[0.20, 0.36]], "unexplained": [0.64], "n_extractions": [8]}
    report = analysis.feedback([400, 0, 800], 4000, TWO_TWISTS, experts, 13)
    assert report["assessment"] == {"twist": "as much", "rock": "as much"}
    assert report["summary"] == ("10% of your motion matches twisting about the long axis, "
                                 "as much as the experts' 4-20%.")
    final = analysis.feedback([400, 0, 800], 4000, TWO_TWISTS, experts, 13, final=True)
    assert "at once" not in final["summary"] and "(0%)" not in final["summary"]


def test_the_verdict_agrees_with_the_rounded_numbers_it_prints():
    experts = {**EXPERTS, "ci_low": [[0.40, 0.02], [0.0, 0.6]]}
    # 39.98% prints as 40%: inside 40-60%, so "as much", never "less ... (40-60%)".
    report = analysis.feedback([1599.2, 0, 0], 4000, TWO_TWISTS, experts, 11)
    assert report["assessment"]["twist"] == "as much"
    assert report["sentences"][1] == ("40% of your motion matches twisting about the long "
                                      "axis, as much as the experts' 40-60%.")


def test_too_few_expert_recordings_give_numbers_but_no_verdict():
    experts = {**EXPERTS, "n_extractions": [1, 9]}
    report = analysis.feedback([600, 400, 200], 4000, TWO_TWISTS, experts, 11)
    assert report["assessment"] == {"twist": None, "rock": None}
    assert report["experts"]["twist"]["too_few"]
    assert report["sentences"][1] == ("25% of your motion matches twisting about the long "
                                      "axis; the experts' 40-60%, from only 1 recording of "
                                      "this tooth group: too few to compare.")
    molar = analysis.feedback([0, 0, 2800], 4000, TWO_TWISTS, experts, 36)
    assert molar["assessment"]["rock"] == "as much" and not molar["experts"]["rock"]["too_few"]


def test_more_explained_than_labelled_is_refused():
    with pytest.raises(ValueError, match="explained"):
        analysis.feedback([800, 800, 0], 1000, TWO_TWISTS, EXPERTS, 11)
    with pytest.raises(ValueError, match="explained"):
        analysis.feedback([-1, 0, 0], 1000, TWO_TWISTS, EXPERTS, 11)


def test_the_experts_unexplained_share_has_its_interval():
    experts = {**EXPERTS, "unexplained_ci_low": [0.35, 0.2], "unexplained_ci_high": [0.55, 0.4]}
    report = analysis.feedback([600, 400, 200], 4000, TWO_TWISTS, experts, 11)
    assert report["sentences"][-1] == ("70% of your motion matches no movement of the "
                                       "library (experts: 35-55%).")


def test_prevalence_by_movement_takes_one_kind_together_with_its_own_interval():
    rng = np.random.default_rng(0)
    labels, groups = [], []
    for _ in range(12):
        n = 1000
        x = np.full(n, -1)
        a, b = rng.integers(100, 400, 2)
        x[:a], x[a:a + b] = 0, 1  # twist 1, then twist 2
        labels.append(x)
        groups.append("incisor")
    by_primitive = analysis.prevalence(labels, groups, 2, n_bootstrap=300)
    by_movement = analysis.prevalence_by_movement(labels, groups, ["twist", "twist"],
                                                  n_bootstrap=300)
    assert by_movement["movements"] == ["twist"]
    total = sum(by_primitive["values"][0])
    assert by_movement["values"][0][0] == pytest.approx(total)
    assert by_movement["values"][0][0] + by_movement["unexplained"][0] == pytest.approx(1.0)
    # Not the sum of the two intervals: the sum's own resamples.
    low, high = by_movement["ci_low"][0][0], by_movement["ci_high"][0][0]
    assert low <= total <= high
    assert high - low < (by_primitive["ci_high"][0][0] - by_primitive["ci_low"][0][0]
                         + by_primitive["ci_high"][0][1] - by_primitive["ci_low"][0][1])
    with pytest.raises(ValueError, match="sample_labels"):
        analysis.prevalence_by_movement([[0, 3]], ["incisor"], ["twist"])


def test_the_unexplained_share_completes_each_group():
    labels = [[0] * 60 + [-1] * 40, [0] * 20 + [1] * 80, [1] * 100]
    table = analysis.prevalence(labels, ["incisor", "incisor", "molar"], 2, n_bootstrap=100)
    for row, rest in zip(table["values"], table["unexplained"], strict=True):
        assert sum(row) + rest == pytest.approx(1.0)
    assert table["unexplained"] == [0.2, 0.0]
    assert table["unexplained_ci_low"][0] <= 0.2 <= table["unexplained_ci_high"][0]


def test_thin_evidence_is_named():
    one = [Primitive(0, (0, 1), [Instance(0, 0, 100)] * 3, kind="twist", name="twist 1")]
    codes = [w["code"] for w in analysis.evidence_warnings(["molar"], one)]
    assert codes == ["few_extractions", "one_group", "few_in_group", "few_instances"]
    many = [Primitive(0, (0, 1), [Instance(k, 0, 100) for k in range(20)], kind="rock",
                      name="rock 1")]
    groups = ["incisor"] * 10 + ["molar"] * 10
    table = {"groups": ["incisor", "molar"], "values": [[0.05], [0.6]],
             "ci_low": [[0.0], [0.5]], "ci_high": [[0.2], [0.7]]}
    (wide,) = analysis.evidence_warnings(groups, many, table)
    assert wide["code"] == "wide_interval" and wide["group"] == "incisor"
    assert wide["message"] == ("In incisors, rock 1 explains 5% of the motion, but anywhere "
                               "in 0-20%: more recordings would narrow it.")


def test_one_recording_is_not_called_stable():
    from mdssb import MDSSB, preprocess, sweep, synthetic

    x = preprocess(synthetic.extraction(11, seed=3))
    model = MDSSB(m_sim="auto", n_bootstrap=5).fit([x])
    assert model.stability_["bootstrap_ari"] == []
    assert model.stability_["bootstrap_ari_mean"] is None
    (row,) = sweep([x], n_bootstrap=5)
    assert row["stability"] is None
