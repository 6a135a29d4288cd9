"""Segment representations: every step of MDSSB works whatever the clustering compares."""

import json

import numpy as np
import pytest
from test_model import _twist_and_rock, segment_truth
from test_stream import RECORDINGS, stream

from mdssb import MDSSB, InputError, adjusted_rand_index, preprocess, sweep, synthetic
from mdssb._represent import (
    REPRESENTATIONS,
    learn_representation,
    magnitude_spectrum,
    represent,
    representation_rows,
)
from mdssb._segment import mean_centre, mse, segment
from mdssb.stream import StreamingLabeller

OTHERS = [r for r in REPRESENTATIONS if r != "shape"]


@pytest.fixture(scope="module")
def models(fitted, expert_features):
    out = {"shape": fitted}
    for r in OTHERS:
        out[r] = MDSSB(m_sim="auto", n_bootstrap=4, representation=r).fit(expert_features)
    return out


# ------------------------------------------------------------------ the representations


def test_shape_is_the_paper_and_the_default(fitted, expert_features):
    windows = segment(expert_features[0], 100)
    np.testing.assert_array_equal(represent(windows), mean_centre(windows))
    assert MDSSB().get_params()["representation"] == "shape"
    explicit = MDSSB(m_sim="auto", n_bootstrap=4, representation="shape").fit(expert_features)
    for a, b in zip(explicit.segment_labels_, fitted.segment_labels_, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(explicit.clusters_, fitted.clusters_)
    assert explicit.m_sim_ == fitted.m_sim_ and explicit.level_scale_ is None


def test_the_default_fit_is_the_papers_steps_composed_by_hand(fitted, expert_features):
    # The representation machinery must leave the paper's path as it was: the same
    # segments, threshold and clusters as segment -> mean_centre -> median energy ->
    # leader clustering, consolidation and re-assignment, with nothing in between.
    from mdssb._auto import cluster_segments

    segments = [mean_centre(segment(x, 100)) for x in expert_features]
    m_sim = float(np.median(np.concatenate([np.mean(s * s, axis=(1, 2)) for s in segments])))
    means, sizes, labels, _ = cluster_segments(lambda: iter(segments), m_sim, 3)
    assert fitted.m_sim_ == m_sim
    assert fitted.m_sim_search_["energy_about"] == "the still segment"
    np.testing.assert_array_equal(fitted.clusters_, means)
    np.testing.assert_array_equal(np.concatenate(fitted.segment_labels_), labels)


@pytest.mark.parametrize("l_seg", [100, 101, 50])
def test_the_spectrum_keeps_the_energy_of_the_tapered_window(l_seg):
    rng = np.random.default_rng(l_seg)
    windows = rng.normal(size=(20, l_seg, 3)) + 5.0
    spectrum = magnitude_spectrum(windows)
    assert spectrum.shape == (20, l_seg // 2 + 1, 3) == (20, representation_rows(l_seg,
                                                                                 "spectrum"), 3)
    # Parseval with the one-sided bins: the mean square over bins is the mean square of
    # the mean-centred window times the (unit mean square) Hann taper, over samples.
    from scipy.signal import get_window
    taper = get_window("hann", l_seg)
    taper /= np.sqrt(np.mean(taper ** 2))
    tapered = mean_centre(windows) * taper[:, None]
    np.testing.assert_allclose(np.mean(spectrum ** 2, axis=1), np.mean(tapered ** 2, axis=1),
                               rtol=1e-10)
    assert (spectrum >= 0).all()


def test_the_spectrum_does_not_see_the_phase_the_shape_does():
    # Two and a half cycles of one rocking movement, the second window started a third
    # of a cycle later: far apart as shapes, close as spectra. Without the taper the
    # cut-off half cycle leaks differently at each phase.
    t = np.arange(100) / 100.0
    a = np.sin(2 * np.pi * 2.5 * t)[None, :, None]
    b = np.sin(2 * np.pi * 2.5 * t + 2 * np.pi / 3)[None, :, None]
    energy = float(np.mean(mean_centre(a) ** 2))
    shape_distance = float(mse(mean_centre(a), mean_centre(b))[0])
    spectrum_distance = float(mse(magnitude_spectrum(a), magnitude_spectrum(b))[0])
    assert shape_distance > energy  # as far apart as two unrelated movements
    assert spectrum_distance < 0.05 * energy
    # Which axis moves still counts: the same movement about another axis is far away.
    other_axis = np.concatenate([np.zeros_like(a), a], axis=2)
    same_axis = np.concatenate([a, np.zeros_like(a)], axis=2)
    assert mse(magnitude_spectrum(same_axis), magnitude_spectrum(other_axis))[0] > energy
    # And so does the tempo: twice as fast is another spectrum.
    fast = np.sin(2 * np.pi * 5.0 * t)[None, :, None]
    assert mse(magnitude_spectrum(a), magnitude_spectrum(fast))[0] > energy


def test_the_level_weighs_at_most_as_much_as_the_rest_or_the_raw_window(expert_features):
    windows = [segment(x, 100) for x in expert_features]
    everything = np.concatenate(windows)
    for r in ("shape+level", "spectrum+level"):
        scale, centre = learn_representation(windows, r)
        rep = represent(everything, r, scale)
        assert rep.shape[1] == representation_rows(100, r)
        part, level = rep[:, :-1], rep[:, -1]
        np.testing.assert_allclose(level.mean(axis=0), 0.0, atol=1e-12 * scale.weight)
        part_var = np.sum(part.var(axis=0))
        level_var = np.sum(level.var(axis=0))
        raw = np.sqrt(part.shape[1])
        # Equal variance, unless that would weigh the level above the raw window's.
        assert scale.weight <= raw * (1 + 1e-12)
        assert level_var <= part_var * (1 + 1e-9)
        assert (level_var == pytest.approx(part_var, rel=1e-9)
                or scale.weight == pytest.approx(raw, rel=1e-12))
        if r.startswith("spectrum"):  # the centre "auto" measures the energy from
            np.testing.assert_allclose(centre, rep.mean(axis=0), atol=1e-12 * rep.max())
        else:
            assert centre is None


def test_a_posture_that_hardly_varies_is_not_scaled_up_into_noise():
    # Three clean movements at one posture, plus a posture noise 10,000 times smaller
    # than the movements: the level must not split the clusters the shape finds.
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 20, endpoint=False)
    shapes = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), t - t.mean()])[:, :, None]
    truth = rng.integers(0, 3, 180)
    windows = shapes[truth] + 5.0 + rng.normal(scale=1e-4, size=(180, 1, 1))
    x = windows.reshape(-1, 1)
    labels = {}
    for r in ("shape", "shape+level"):
        model = MDSSB(l_seg=20, m_sim=0.02, min_cluster_size=1, n_bootstrap=0,
                      representation=r).fit([x], channels=["rz"])
        labels[r] = model.segment_labels_[0]
    assert adjusted_rand_index(truth, labels["shape"]) == 1.0
    assert adjusted_rand_index(truth, labels["shape+level"]) == 1.0


def test_the_level_weight_does_not_depend_on_where_the_postures_lie():
    rng = np.random.default_rng(1)
    windows = rng.normal(size=(200, 20, 2)) + rng.normal(scale=3.0, size=(200, 1, 2))
    near, _ = learn_representation([windows], "shape+level")
    far, _ = learn_representation([windows + 1e7], "shape+level")  # 10 km away, in mm
    assert near.weight < np.sqrt(20)  # the equal-variance weight, not the cap
    assert far.weight == pytest.approx(near.weight, rel=1e-6)
    np.testing.assert_allclose(far.centre - 1e7, near.centre, atol=1e-6)


def test_a_library_at_one_posture_gets_the_raw_windows_level_weight():
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(50, 20, 2))
    windows -= windows.mean(axis=1, keepdims=True)  # every window at the same level
    scale, _ = learn_representation([windows], "shape+level")
    assert scale.weight == np.sqrt(20)
    np.testing.assert_allclose(represent(windows, "shape+level", scale)[:, -1], 0.0,
                               atol=1e-12)


def test_an_unknown_representation_is_named():
    with pytest.raises(InputError, match="representation: must be one of shape, spectrum"):
        MDSSB(representation="wavelet").fit([np.zeros((300, 3))])
    with pytest.raises(InputError, match="representation"):
        sweep([np.zeros((300, 3))], representation=["shape", "fft"])
    with pytest.raises(ValueError, match="needs the library's level scale"):
        represent(np.zeros((2, 10, 1)), "shape+level")


# ----------------------------------------------------------- every step, every representation


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_the_study_finding_holds_for_every_representation(models, expert_groups,
                                                          representation):
    """Twisting prevails in incisors, rocking in molars (Table I), whatever is compared."""
    share = _twist_and_rock(models[representation], expert_groups)
    assert share["incisor"]["twist"] > share["molar"]["twist"] + 0.2
    assert share["molar"]["rock"] > share["incisor"]["rock"] + 0.2
    assert share["incisor"]["twist"] > share["incisor"]["rock"]
    assert share["molar"]["rock"] > share["molar"]["twist"]


@pytest.mark.parametrize("representation", OTHERS)
def test_clusters_live_in_the_representation_primitives_in_time(models, expert_features,
                                                                representation):
    model = models[representation]
    rows = representation_rows(100, representation)
    assert model.clusters_.shape[1:] == (rows, 3)
    assert (model.level_scale_ is not None) == representation.endswith("+level")
    for p in model.primitives_:
        # The mean curve is of the instances' samples, resampled to their median length,
        # never of bins: the mean of the first instance length's own mean-centred curves.
        lengths = [i.end - i.start for i in p.instances]
        assert p.mean_curve.shape == (int(np.median(lengths)), 3)
        assert p.mean_curve.shape[0] >= 100 * len(p.labels)
        for inst in p.instances:
            assert (model.sample_labels_[inst.extraction][inst.start:inst.end] == p.id).all()
    kinds = {p.kind for p in model.primitives_}
    assert {"twist", "rock"} <= kinds  # energy shares of time-domain curves name them
    labels = np.concatenate(model.segment_labels_)
    assert model.stability_["outlier_share"] == pytest.approx(np.mean(labels < 0))
    # Consolidation left no two cluster means closer than the threshold.
    from mdssb._segment import pairwise_mse
    d = pairwise_mse(model.clusters_)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= model.m_sim_
    # Clusters below min_cluster_size were dropped.
    assert (model.cluster_sizes_ >= model.min_cluster_size).all()


@pytest.mark.parametrize("representation", OTHERS)
def test_auto_threshold_and_its_stability_report(models, expert_features, representation):
    model = models[representation]
    segments = np.concatenate(list(model._segments(expert_features)))
    centre = segments.mean(axis=0) if representation.startswith("spectrum") else 0.0
    energies = np.mean((segments - centre) ** 2, axis=(1, 2))
    assert model.m_sim_ == pytest.approx(float(np.median(energies)), rel=1e-9)
    assert model.m_sim_search_["energy_about"] == (
        "the library's mean spectrum" if representation.startswith("spectrum")
        else "the still segment")
    report = model.stability_
    assert set(report["neighbour_ari"]) == {"x0.5", "x0.8", "x1.25", "x2"}
    assert len(report["bootstrap_ari"]) == 4 and report["bootstrap_ari_mean"] > 0.3


@pytest.mark.parametrize("representation", OTHERS)
def test_predict_and_the_library_json_give_the_training_labels(models, expert_features,
                                                               representation):
    model = models[representation]
    again = MDSSB.from_json(model.to_json(include_training=False))
    assert again.representation == representation
    np.testing.assert_array_equal(again.clusters_, model.clusters_)
    for a, b, c in zip(model.predict(expert_features), again.predict(expert_features),
                       model.segment_labels_, strict=True):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, c)
    # Strict JSON: the level scale is plain numbers.
    json.loads(model.to_json(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))


def test_a_malformed_library_is_refused_naming_it(models):
    data = models["spectrum+level"].to_dict(include_training=False)
    cases = [
        ({"level_scale": None}, "needs its level_scale"),
        ({"level_scale": {"centre": [0.0], "weight": 1.0}}, r"level_scale.centre has shape"),
        ({"clusters": np.asarray(data["clusters"])[:, :-1].tolist()}, "do not fit"),
        ({"params": {**data["params"], "representation": "shape"}}, "do not fit"),
        ({"params": {**data["params"], "representation": "fft"}}, "representation"),
    ]
    for change, message in cases:
        with pytest.raises(InputError, match=message):
            MDSSB.from_dict({**data, **change})


def test_a_library_saved_before_representations_loads_as_shape(fitted, expert_features):
    data = fitted.to_dict(include_training=False)
    del data["params"]["representation"], data["level_scale"]
    old = MDSSB.from_dict(data)
    assert old.representation == "shape" and old.level_scale_ is None
    for a, b in zip(old.predict(expert_features[:5]), fitted.segment_labels_[:5], strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("representation", OTHERS)
def test_sharded_fit_stays_close_to_the_single_pass(models, expert_library, expert_features,
                                                    expert_groups, representation):
    # Sharding moves the labels about as far as reordering the extractions moves the
    # single pass (docs/algorithm.md); measured here: shards 0.47-0.84 against the single
    # pass, reorderings 0.41-0.85, for the three representations.
    single = models[representation]
    params = {"m_sim": single.m_sim_, "n_bootstrap": 0, "representation": representation}
    sharded = MDSSB(n_shards=4, **params).fit(expert_features)
    if single.level_scale_:  # learned from the whole library, before the shards
        assert sharded.level_scale_.weight == single.level_scale_.weight
    a = np.concatenate(single.segment_labels_)
    b = np.concatenate(sharded.segment_labels_)
    reordered = []
    for seed in range(3):
        order = np.random.default_rng(seed).permutation(len(expert_features))
        other = MDSSB(**params).fit([expert_features[i] for i in order])
        back = np.argsort(order)
        reordered.append(adjusted_rand_index(a, np.concatenate(
            [other.segment_labels_[back[k]] for k in range(len(expert_features))])))
    assert adjusted_rand_index(a, b) >= min(reordered) - 0.1
    truth = np.concatenate([segment_truth(e, len(x))
                            for e, x in zip(expert_library, expert_features, strict=True)])
    assert adjusted_rand_index(truth, b) >= 0.8 * adjusted_rand_index(truth, a)
    share = _twist_and_rock(sharded, expert_groups)
    assert share["incisor"]["twist"] > share["molar"]["twist"]
    assert share["molar"]["rock"] > share["incisor"]["rock"]


def test_a_sweep_tries_each_representation(models, expert_features):
    rows = sweep(expert_features[:20], m_sim=["auto"], representation=list(REPRESENTATIONS),
                 n_bootstrap=0)
    assert [r["representation"] for r in rows] == list(REPRESENTATIONS)
    for r in rows:
        model = MDSSB(m_sim="auto", n_bootstrap=0,
                      representation=r["representation"]).fit(expert_features[:20])
        assert r["m_sim_used"] == model.m_sim_ and r["n_clusters"] == len(model.clusters_)


# --------------------------------------------------------------------------- live labels


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_live_labels_agree_with_batch_labels_for_every_representation(models, representation):
    """At least 99% of windows get their batch label once 1.5 s of lookahead has come
    (97% at the default 1 s).

    The live filter sees ``lookahead_s`` of signal past a window, the batch filter the
    whole recording; what differs is a window near two clusters at once taking the other.
    Measured on these nine recordings (588 windows): at the default 1 s shape 98.5%,
    spectrum 98.8%, shape+level and spectrum+level 99.3%; at 1.5 s 99.8-100%. With twelve
    more (1,308 windows): 98.6-99.2% at 1 s, 99.5-99.9% at 1.5 s, 99.9-100% at 2 s
    (docs/algorithm.md).
    """
    model = models[representation]
    for lookahead, floor in ((1.0, 0.97), (1.5, 0.99)):
        agree = total = 0
        for code, seed in RECORDINGS:
            e = synthetic.extraction(code, seed=seed)
            batch = model.predict([preprocess(e)])[0]
            labeller = StreamingLabeller(model, lookahead, tooth_frame=e.tooth_frame)
            events = stream(labeller, e, np.random.default_rng(seed))
            live = [ev["cluster"] for ev in events if ev["type"] == "segment"]
            assert len(live) == len(batch)
            agree += int(np.sum(np.asarray(live) == batch))
            total += len(batch)
        assert agree / total >= floor, (lookahead, agree, total)
