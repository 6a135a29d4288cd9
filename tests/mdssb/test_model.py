import json

import numpy as np
import pytest

from mdssb import MDSSB, adjusted_rand_index, analysis, preprocess, synthetic
from mdssb.synthetic import MOTIONS


def grid_truth(extraction, n_samples):
    """Ground-truth motion code of each preprocessed (100 Hz grid) sample."""
    at = extraction.t[0] + np.arange(n_samples) / 100.0
    idx = np.clip(np.searchsorted(extraction.t, at), 0, len(extraction.t) - 1)
    return extraction.truth[idx]


def segment_truth(extraction, n_samples, l_seg=100):
    truth = grid_truth(extraction, n_samples)
    n = n_samples // l_seg
    return np.array([np.bincount(truth[k * l_seg:(k + 1) * l_seg]).argmax() for k in range(n)])


def test_fitted_attributes_follow_the_contract(fitted, expert_features):
    assert len(fitted.segment_labels_) == len(expert_features)
    for x, seg, smp in zip(expert_features, fitted.segment_labels_, fitted.sample_labels_,
                           strict=True):
        assert len(seg) == len(x) // fitted.l_seg
        assert len(smp) == len(x)
        assert seg.min() >= -1 and seg.max() < len(fitted.clusters_)
        assert smp.min() >= -1 and smp.max() < len(fitted.primitives_)
        # The tail shorter than one segment is never explained.
        assert (smp[len(seg) * fitted.l_seg:] == -1).all()
    assert fitted.clusters_.shape[1:] == (fitted.l_seg, 3)
    assert fitted.m_sim_ > 0 and fitted.primitives_


def test_predict_reproduces_the_training_labels(fitted, expert_features):
    again = fitted.predict(expert_features)
    for a, b in zip(again, fitted.segment_labels_, strict=True):
        np.testing.assert_array_equal(a, b)


def test_primitive_instances_are_the_mined_cuts(fitted):
    spans = fitted.primitive_spans(fitted.segment_labels_)
    from_primitives = sorted(
        (i.extraction, i.start, i.end, p.id) for p in fitted.primitives_ for i in p.instances
    )
    from_spans = sorted(
        (k, s["start"], s["end"], s["primitive"]) for k, row in enumerate(spans) for s in row
    )
    assert from_primitives == from_spans
    for p in fitted.primitives_:
        for inst in p.instances:
            labels = fitted.segment_labels_[inst.extraction][
                inst.start // fitted.l_seg: inst.end // fitted.l_seg]
            collapsed = [int(x) for i, x in enumerate(labels) if i == 0 or x != labels[i - 1]]
            assert tuple(collapsed) == p.labels


def test_primitive_objects_describe_their_instances(fitted):
    for p in fitted.primitives_:
        assert p.kind in ("twist", "rock", "compound")
        assert p.mean_curve.shape == p.spread.shape and p.mean_curve.shape[1] == 3
        assert sum(p.energy_share.values()) == pytest.approx(1.0)
        d = p.duration_s
        assert d["min"] <= d["median"] <= d["max"] and d["min"] >= len(p.labels) * 1.0 - 1e-9


def test_twisting_prevails_in_incisors_and_rocking_in_molars(fitted, expert_groups):
    """The study's finding, recovered from synthetic data that follows Table I."""
    kinds = [p.kind for p in fitted.primitives_]
    assert "twist" in kinds and "rock" in kinds
    table = analysis.prevalence(fitted.sample_labels_, expert_groups, len(kinds), n_bootstrap=200)
    values = np.array(table["values"])
    g = table["groups"]

    def explained(group, kind):
        return sum(values[g.index(group)][p] for p, k in enumerate(kinds) if k == kind)

    assert explained("incisor", "twist") > explained("molar", "twist") + 0.2
    assert explained("molar", "rock") > explained("incisor", "rock") + 0.2
    assert explained("incisor", "twist") > explained("incisor", "rock")
    assert explained("molar", "rock") > explained("molar", "twist")


def test_segment_labels_recover_the_ground_truth(fitted, expert_library, expert_features):
    truth = np.concatenate([segment_truth(e, len(x)) for e, x in zip(
        expert_library, expert_features, strict=True)])
    labels = np.concatenate(fitted.segment_labels_)
    ari = adjusted_rand_index(truth, labels)
    rng = np.random.default_rng(0)
    null = max(adjusted_rand_index(truth, rng.permutation(labels)) for _ in range(20))
    # One-second windows straddle the ~1 s strokes, so a window rarely holds one motion
    # alone; the labels must still carry the motion far beyond chance.
    assert ari > 0.15 and ari > 10 * max(null, 0.005)
    # Clusters that hold moving segments are pure in kind: twist and rock are never mixed.
    kind_of = {m: m.rstrip("+-") for m in MOTIONS}
    for k in range(len(fitted.clusters_)):
        members = [kind_of[MOTIONS[t]] for t in truth[labels == k]]
        moving = [m for m in members if m != "rest"]
        if len(moving) >= 50 and len(set(moving)) > 1:
            top = max(set(moving), key=moving.count)
            energy = (fitted.clusters_[k] ** 2).mean()
            # Only the low-energy cluster (small early strokes and holding still) mixes.
            if energy > np.median((fitted.clusters_ ** 2).mean(axis=(1, 2))):
                assert moving.count(top) / len(moving) > 0.9


def test_auto_threshold_is_the_median_segment_energy_with_its_stability(fitted,
                                                                         expert_features):
    from mdssb._segment import mean_centre, segment

    energies = np.concatenate([(mean_centre(segment(x, 100)) ** 2).mean(axis=(1, 2))
                               for x in expert_features])
    assert fitted.m_sim_ == pytest.approx(np.median(energies))
    assert fitted.m_sim_search_["rule"] == "median segment energy"
    stab = fitted.stability_
    assert set(stab["neighbour_ari"]) == {"x0.5", "x0.8", "x1.25", "x2"}
    # Fewer clusters at a looser threshold, more at a stricter one.
    assert stab["neighbour_clusters"]["x0.5"] > len(fitted.clusters_) > \
        stab["neighbour_clusters"]["x2"]
    assert len(stab["bootstrap_ari"]) == 4
    assert all(-1 <= a <= 1 for a in stab["bootstrap_ari"])
    assert stab["bootstrap_ari_mean"] > 0.3


def test_auto_threshold_follows_the_data_scale_and_not_the_library_size():
    small = [preprocess(e) for e in synthetic.library(12, seed=1)]
    large = [preprocess(e) for e in synthetic.library(60, seed=2)]
    a = MDSSB(m_sim="auto", n_bootstrap=0).fit(small)
    b = MDSSB(m_sim="auto", n_bootstrap=0).fit(large)
    assert 0.7 < a.m_sim_ / b.m_sim_ < 1.4
    scaled = MDSSB(m_sim="auto", n_bootstrap=0).fit([10 * x for x in small])
    assert scaled.m_sim_ == pytest.approx(100 * a.m_sim_)
    for x, y in zip(scaled.segment_labels_, a.segment_labels_, strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="flat"):
        MDSSB(m_sim="auto").fit([np.zeros((500, 3))])


def test_json_round_trip_keeps_the_library(fitted, expert_features):
    text = fitted.to_json()
    again = MDSSB.from_json(text)
    # Bit for bit: JSON keeps every float64, and nothing is computed on the way.
    np.testing.assert_array_equal(again.clusters_, fitted.clusters_)
    assert again.m_sim_ == fitted.m_sim_
    assert [p.to_dict() for p in again.primitives_] == [p.to_dict() for p in fitted.primitives_]
    for a, b in zip(again.predict(expert_features[:5]), fitted.segment_labels_[:5], strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(again.sample_labels_, fitted.sample_labels_, strict=True):
        np.testing.assert_array_equal(a, b)
    # Without the training labels it still labels new data.
    slim = MDSSB.from_dict(json.loads(fitted.to_json(include_training=False)))
    assert not hasattr(slim, "segment_labels_")
    np.testing.assert_array_equal(slim.predict(expert_features[:1])[0], fitted.segment_labels_[0])
    with pytest.raises(ValueError, match="format"):
        MDSSB.from_dict({"format": "something else"})


def _ramp_library():
    """Extractions made of one-segment shapes 1, 2, 3 repeating, so the primitive is known."""
    ramp = np.linspace(-1.0, 1.0, 10)
    shapes = {1: np.column_stack([ramp, 0 * ramp]), 2: np.column_stack([-ramp, 0 * ramp]),
              3: np.column_stack([0 * ramp, ramp])}
    out = []
    for order in ([1, 2, 3, 1, 2, 3, 1, 2, 3], [1, 2, 3, 1, 2, 3], [3, 1, 2, 3, 1, 2, 3]):
        out.append(np.concatenate([shapes[k] for k in order]) * 0.1)
    return out


def test_a_known_sequence_is_found_as_one_primitive():
    model = MDSSB(l_seg=10, m_sim=1e-4, q=0.5, min_cluster_size=1).fit(_ramp_library(),
                                                                       channels=["a", "b"])
    assert len(model.clusters_) == 3
    assert [p.labels for p in model.primitives_][0] == (0, 1, 2)
    # Two of the three shapes move channel a, one moves b.
    assert model.primitives_[0].energy_share["a"] == pytest.approx(2 / 3)
    assert model.sample_labels_[0][:90].tolist() == [0] * 90


def test_predict_on_short_and_unlike_data(fitted):
    short = np.zeros((50, 3))
    assert fitted.predict([short])[0].shape == (0,)
    wild = np.sin(np.linspace(0, 40, 300))[:, None] * np.array([[5.0, -5.0, 5.0]])
    assert (fitted.predict([wild])[0] == -1).all()


@pytest.mark.parametrize(
    ("params", "message"),
    [({"l_seg": 1}, "l_seg"), ({"l_seg": 2.5}, "l_seg"), ({"m_sim": -1}, "m_sim"),
     ({"m_sim": "big"}, "m_sim"), ({"m_sim": float("nan")}, "m_sim"), ({"q": 1.5}, "q"),
     ({"min_cluster_size": 0}, "min_cluster_size"), ({"n_iter": 0}, "n_iter"),
     ({"fs": 0}, "fs")],
)
def test_bad_parameters_are_named(params, message):
    with pytest.raises(ValueError, match=message):
        MDSSB(**params).fit([np.zeros((300, 3))])


@pytest.mark.parametrize(
    ("features", "message"),
    [([], "no extractions"), ([np.zeros((50, 3))], "long enough for one segment"),
     ([np.zeros(300)], r"features\[0\]: expected shape"),
     ([np.zeros((300, 3)), np.zeros((300, 2))], r"features\[1\]: has 2 channels"),
     ([np.full((300, 3), np.nan)], r"features\[0\]: sample 0 is not finite"),
     ([[["a", "b", "c"]] * 300], r"features\[0\]: must be a numeric"), (5, "list of")],
)
def test_bad_features_are_named(features, message):
    with pytest.raises(ValueError, match=message):
        MDSSB(m_sim=0.01).fit(features)


def test_unfitted_model_refuses_to_predict():
    with pytest.raises(RuntimeError, match="fit"):
        MDSSB().predict([np.zeros((300, 3))])


def test_fit_is_deterministic_and_init_holds_no_logic():
    library = synthetic.library(8, seed=11)
    features = [preprocess(e) for e in library]
    a = MDSSB(m_sim="auto", n_bootstrap=2).fit(features)
    b = MDSSB(m_sim="auto", n_bootstrap=2).fit(features)
    assert a.m_sim_ == b.m_sim_ and a.stability_ == b.stability_
    assert [p.labels for p in a.primitives_] == [p.labels for p in b.primitives_]
    model = MDSSB(l_seg="nonsense")
    assert model.get_params()["l_seg"] == "nonsense"  # validated at fit, as in scikit-learn


def test_library_json_is_strict_json_without_bootstrap_resamples():
    features = [preprocess(e) for e in synthetic.library(6, seed=12)]
    model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    data = json.loads(model.to_json(), parse_constant=refuse)
    assert data["stability"]["bootstrap_ari_mean"] is None


def _twist_and_rock(model, groups):
    table = analysis.prevalence(model.sample_labels_, groups, len(model.primitives_),
                                n_bootstrap=0)
    share = {g: {"twist": 0.0, "rock": 0.0} for g in table["groups"]}
    for i, g in enumerate(table["groups"]):
        for k, p in enumerate(model.primitives_):
            if p.kind in ("twist", "rock"):
                share[g][p.kind] += table["values"][i][k]
    return share


@pytest.mark.parametrize("n_shards", [2, 4, 8])
def test_sharded_clustering_stays_within_the_documented_distance(
        fitted, expert_library, expert_features, expert_groups, n_shards):
    # docs/algorithm.md: agreement with the single pass at ARI >= 0.5 (what the single
    # pass itself varies by when only the order of the extractions changes), no worse
    # against the ground truth, and the study's finding intact.
    sharded = MDSSB(m_sim=fitted.m_sim_, n_bootstrap=0, n_shards=n_shards).fit(
        expert_features)
    sequential = np.concatenate(fitted.segment_labels_)
    labels = np.concatenate(sharded.segment_labels_)
    assert adjusted_rand_index(sequential, labels) >= 0.5
    truth = np.concatenate([segment_truth(e, len(x))
                            for e, x in zip(expert_library, expert_features, strict=True)])
    assert adjusted_rand_index(truth, labels) >= 0.8 * adjusted_rand_index(truth, sequential)
    share = _twist_and_rock(sharded, expert_groups)
    assert share["incisor"]["twist"] > share["molar"]["twist"]
    assert share["molar"]["rock"] > share["incisor"]["rock"]


def test_one_shard_is_the_single_pass_and_shards_are_checked(fitted, expert_features):
    one = MDSSB(m_sim=fitted.m_sim_, n_bootstrap=0, n_shards=1).fit(expert_features)
    for a, b in zip(one.segment_labels_, fitted.segment_labels_, strict=True):
        np.testing.assert_array_equal(a, b)
    many = MDSSB(m_sim=fitted.m_sim_, n_bootstrap=0, n_shards=1000).fit(expert_features[:3])
    assert len(many.segment_labels_) == 3  # more shards than extractions: one each
    with pytest.raises(ValueError, match="n_shards: must be an integer >= 1"):
        MDSSB(n_shards=0).fit(expert_features)
