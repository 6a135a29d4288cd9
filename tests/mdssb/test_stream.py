import json

import numpy as np
import pytest

from mdssb import preprocess, synthetic
from mdssb.stream import StreamingLabeller

RECORDINGS = [(11, 101), (21, 102), (13, 103), (33, 104), (24, 105), (45, 106), (16, 107),
              (36, 108), (47, 109)]


def stream(labeller, e, rng, max_batch=40):
    events, i = [], 0
    while i < len(e.t):
        j = min(i + int(rng.integers(1, max_batch)), len(e.t))
        events += labeller.push(e.t[i:j], e.position[i:j], e.quaternion[i:j], e.force[i:j],
                                e.torque[i:j])
        i = j
    return events + labeller.end()


def assert_same_events(got, want, m_sim):
    """The same events, their ``distance`` to rounding.

    Batched differently, a window's grid points and its filtered chunk come out of array
    operations of other shapes, which may take other SIMD paths, so a distance can differ
    in its last bits (1e-16 of the features' scale, a far smaller share of the distance).
    Everything else (windows, clusters, primitives, sample indices and times) must agree
    exactly; distances to 1e-9 relative, or 1e-12 of m_sim near zero. A window filtered
    with other samples still fails that by far: 0.1 s less context moves a distance by
    1e-3 of itself (median over a recording).
    """
    def without_distance(events):
        return [{k: v for k, v in ev.items() if k != "distance"} for ev in events]

    assert without_distance(got) == without_distance(want)
    np.testing.assert_allclose([ev.get("distance", 0.0) for ev in got],
                               [ev.get("distance", 0.0) for ev in want],
                               rtol=1e-9, atol=1e-12 * m_sim)


def test_live_labels_agree_with_batch_labels(fitted):
    agree = total = 0
    for code, seed in RECORDINGS:
        e = synthetic.extraction(code, seed=seed)
        batch = fitted.predict([preprocess(e)])[0]
        events = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame), e,
                        np.random.default_rng(seed))
        live = [ev for ev in events if ev["type"] == "segment"]
        assert [ev["segment"] for ev in live] == list(range(len(batch)))
        agree += sum(int(ev["cluster"] == b) for ev, b in zip(live, batch, strict=True))
        total += len(batch)
    assert agree / total >= 0.95


def test_primitive_events_match_batch_instances(fitted):
    found = expected = matched = 0
    for code, seed in RECORDINGS[:4]:
        e = synthetic.extraction(code, seed=seed)
        batch = fitted.primitive_spans(fitted.predict([preprocess(e)]))[0]
        events = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame), e,
                        np.random.default_rng(seed))
        live = [(ev["primitive"], ev["start"], ev["end"]) for ev in events
                if ev["type"] == "primitive"]
        assert len(set(live)) == len(live)  # never reported twice
        want = {(s["primitive"], s["start"], s["end"]) for s in batch}
        found += len(live)
        expected += len(want)
        matched += len(want & set(live))
    assert expected > 0
    assert matched / expected >= 0.9 and matched / max(found, 1) >= 0.9


def test_a_window_is_labelled_once_its_lookahead_has_arrived(fitted):
    e = synthetic.extraction(11, seed=5, noise=False)
    labeller = StreamingLabeller(fitted, lookahead_s=1.0, tooth_frame=e.tooth_frame)
    first_event_at = None
    for i in range(len(e.t)):
        events = labeller.push(e.t[i], e.position[i], e.quaternion[i], e.force[i], e.torque[i])
        segments = [ev for ev in events if ev["type"] == "segment"]
        if segments:
            first_event_at = e.t[i] - e.t[0]
            assert segments[0]["segment"] == 0 and len(segments) == 1
            assert segments[0]["start"] == 0 and segments[0]["end"] == 100
            break
    # Window 0 ends at sample 99 (0.99 s); one second of lookahead after it.
    assert first_event_at == pytest.approx(1.99, abs=0.011)


def test_any_batch_size_gives_the_same_windows(fitted):
    e = synthetic.extraction(46, seed=8)
    results = []
    for max_batch in (2, 300, 5000):
        events = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame), e,
                        np.random.default_rng(1), max_batch)
        results.append([ev["cluster"] for ev in events if ev["type"] == "segment"])
    assert len(results[0]) == len(results[1]) == len(results[2])
    assert np.mean(np.array(results[0]) == np.array(results[2])) >= 0.95


def test_a_window_label_does_not_depend_on_how_its_samples_were_batched(fitted):
    # A window is filtered with exactly lookahead_s of signal after it, not with
    # whatever the last push happened to bring, so pushes of 1 to 60 samples (each
    # readying at most one window) give the same events to rounding.
    e = synthetic.extraction(21, seed=12)
    results = []
    for max_batch, seed in ((2, 1), (60, 2), (60, 3)):
        events = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame), e,
                        np.random.default_rng(seed), max_batch)
        results.append([ev for ev in events if ev["type"] == "segment"])
    for other in results[1:]:
        assert_same_events(other, results[0], fitted.m_sim_)


def test_labeller_accepts_a_library_as_json(fitted):
    e = synthetic.extraction(11, seed=9, duration_s=12)
    from_json = StreamingLabeller(fitted.to_json(include_training=False),
                                  tooth_frame=e.tooth_frame)
    from_model = StreamingLabeller(fitted, tooth_frame=e.tooth_frame)
    a = from_json.push(e.t, e.position, e.quaternion, e.force, e.torque) + from_json.end()
    b = from_model.push(e.t, e.position, e.quaternion, e.force, e.torque) + from_model.end()
    # The same pushes through the same operations; the clusters read back from JSON are
    # the same numbers (JSON keeps every float64), so the events are equal to the bit.
    assert a == b and a
    assert from_json.n_samples == len(e.t) and from_json.n_segments == len(e.t) // 100


def test_bad_samples_raise_and_leave_the_labeller_usable(fitted):
    e = synthetic.extraction(21, seed=4, duration_s=10)
    labeller = StreamingLabeller(fitted, tooth_frame=e.tooth_frame)
    labeller.push(e.t[:300], e.position[:300], e.quaternion[:300])
    with pytest.raises(ValueError, match="does not follow"):
        labeller.push(e.t[100:200], e.position[100:200], e.quaternion[100:200])
    bad = e.position[300:310].copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="position: sample 3"):
        labeller.push(e.t[300:310], bad, e.quaternion[300:310])
    with pytest.raises(ValueError, match="quaternion"):
        labeller.push(e.t[300:310], e.position[300:310], np.zeros((10, 4)))
    with pytest.raises(ValueError, match="t: jumps by 1e"):  # a clock error, not a pause
        labeller.push(e.t[300:301] + 1e9, e.position[300:301], e.quaternion[300:301])
    assert labeller.n_samples == 300
    labeller.push(e.t[300:], e.position[300:], e.quaternion[300:])
    labeller.end()
    assert labeller.n_segments == len(e.t) // 100
    with pytest.raises(ValueError, match="ended"):
        labeller.push(e.t[-1] + 1, e.position[-1], e.quaternion[-1])


def test_bad_construction_is_named(fitted):
    with pytest.raises(ValueError, match="model_or_library"):
        StreamingLabeller(42)
    with pytest.raises(ValueError, match="lookahead_s"):
        StreamingLabeller(fitted, lookahead_s=-1)
    with pytest.raises(ValueError, match="preprocessing"):
        StreamingLabeller(fitted, preprocessing={"wobble": 1})
    with pytest.raises(ValueError, match="channels"):
        StreamingLabeller(fitted, preprocessing={"channels": ["fx", "fy", "fz"]})


def test_events_are_plain_json(fitted):
    # Events go over the wire as JSON as they are; numpy scalars would not encode.
    e = synthetic.extraction(11, seed=101)
    labeller = StreamingLabeller(fitted, tooth_frame=e.tooth_frame)
    events = stream(labeller, e, np.random.default_rng(0))
    assert any(ev["type"] == "primitive" for ev in events)
    assert json.loads(json.dumps(events)) == events
    spans = fitted.primitive_spans(fitted.predict([preprocess(e)]))[0]
    assert json.loads(json.dumps(spans)) == spans


def test_holding_batches_until_ready_at_gives_the_same_events(fitted):
    e = synthetic.extraction(16, seed=102)
    eager = StreamingLabeller(fitted, tooth_frame=e.tooth_frame)
    held = StreamingLabeller(fitted, tooth_frame=e.tooth_frame)
    assert held.ready_at is None
    a, b, waiting, pushes = [], [], [], 0
    for i in range(0, len(e.t), 7):
        rows = [x[i:i + 7] for x in (e.t, e.position, e.quaternion, e.force, e.torque)]
        a += eager.push(*rows)
        waiting.append(rows)
        if held.ready_at is None or rows[0][-1] >= held.ready_at:
            b += held.push(*(np.concatenate(column) for column in zip(*waiting, strict=True)))
            waiting, pushes = [], pushes + 1
    if waiting:
        b += held.push(*(np.concatenate(column) for column in zip(*waiting, strict=True)))
    assert_same_events(b + held.end(), a + eager.end(), fitted.m_sim_)
    assert pushes <= held.n_segments + 2  # about one push per window


def test_label_many_gives_each_labeller_its_own_events(fitted):
    recordings = [synthetic.extraction(code, seed=seed) for code, seed in RECORDINGS[:4]]
    alone = [StreamingLabeller(fitted, tooth_frame=e.tooth_frame) for e in recordings]
    together = [StreamingLabeller(fitted, tooth_frame=e.tooth_frame) for e in recordings]
    a, b = [[] for _ in recordings], [[] for _ in recordings]
    for i in range(0, max(len(e.t) for e in recordings), 250):
        for k, e in enumerate(recordings):
            rows = [x[i:i + 250] for x in (e.t, e.position, e.quaternion, e.force, e.torque)]
            a[k] += alone[k].push(*rows)
            assert together[k].push(*rows, label=False) == []
        for k, events in enumerate(StreamingLabeller.label_many(together)):
            b[k] += events
    for x, lb_alone, y, lb_together in zip(a, alone, b, together, strict=True):
        assert_same_events(y + lb_together.end(), x + lb_alone.end(), fitted.m_sim_)
    assert all(lb.n_segments >= 10 for lb in together)
