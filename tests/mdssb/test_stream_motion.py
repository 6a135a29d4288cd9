"""The motion a segment event carries (``motion_hz``) for a display to plot."""

import json

import numpy as np
import pytest
from test_stream import assert_same_events, stream

from mdssb import InputError, preprocess, synthetic
from mdssb.stream import StreamingLabeller


def segments(events):
    return [ev for ev in events if ev["type"] == "segment"]


def test_each_window_carries_its_features_at_ten_hertz_like_batch(fitted):
    e = synthetic.extraction(11, seed=201, duration_s=20)
    events = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame, motion_hz=10), e,
                    np.random.default_rng(1))
    batch = preprocess(e, tooth_frame=e.tooth_frame)
    step = 10
    n_channels = len(fitted.channels_)
    errors = []
    for ev in segments(events):
        assert list(ev["motion"]) == list(fitted.channels_)
        motion = np.asarray(list(ev["motion"].values()))
        assert motion.shape == (n_channels, fitted.l_seg // step)
        errors.append(np.abs(motion - batch[ev["start"]:ev["end"]:step].T).max())
    # Live features are the batch ones but for the filter's edge effects (the 1 s
    # look-ahead) and the rounding: at most a few percent of the motion's range, about
    # 1% typically, which a plot does not show.
    scale = np.abs(batch).max()
    assert max(errors) < 0.05 * scale, (max(errors), scale)
    assert np.median(errors) < 0.02 * scale, (np.median(errors), scale)
    assert json.loads(json.dumps(events)) == events


def test_motion_leaves_every_label_and_primitive_as_it_was(fitted):
    e = synthetic.extraction(24, seed=202, duration_s=15)
    plain = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame), e,
                   np.random.default_rng(2))
    with_motion = stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame, motion_hz=10),
                         e, np.random.default_rng(2))
    assert all("motion" not in ev for ev in plain)
    stripped = [{k: v for k, v in ev.items() if k != "motion"} for ev in with_motion]
    assert_same_events(stripped, plain, fitted.m_sim_)


def test_motion_is_compact(fitted):
    e = synthetic.extraction(16, seed=203, duration_s=30)
    events = segments(stream(StreamingLabeller(fitted, tooth_frame=e.tooth_frame,
                                               motion_hz=10), e, np.random.default_rng(3)))
    per_second = len(json.dumps([ev["motion"] for ev in events])) / (len(events)
                                                                     * fitted.l_seg / 100)
    # A 10-minute session's log grows by at most ~180 kB for its plot.
    assert per_second < 300, per_second


@pytest.mark.parametrize("hz", [0, -1, 1000])
def test_a_motion_rate_beyond_the_sample_rate_is_refused(fitted, hz):
    with pytest.raises(InputError) as raised:
        StreamingLabeller(fitted, motion_hz=hz)
    assert raised.value.field == "motion_hz"
