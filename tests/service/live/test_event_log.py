import json
import math

from service.live.event_log import EventLog, encode

SEGMENT = {"type": "segment", "segment": 0, "start": 0, "end": 100, "t_start": 0.0,
           "t_end": 1.0, "cluster": 2, "distance": 0.25,
           "motion": {"rx": [0.1, 0.2], "ry": [0.0, -0.1], "rz": [0.3, 0.3]}}


def test_the_log_replays_every_event_in_order_as_the_stream_sends_it():
    log = EventLog()
    events = [SEGMENT, {"type": "gap", "from_seq": 3, "to_seq": 7},
              {"type": "rejected", "count": 1, "reasons": ["seq 9: t is NaN"]}]
    log.extend(events[:2])
    log.extend(events[2:])
    assert len(log) == 3
    assert log.to_list() == events
    # Text the event stream sends as is: what its own encoder makes of the dict.
    assert log.since(0) == [(e["type"], json.dumps(e)) for e in events]
    assert log.since(2) == [("rejected", json.dumps(events[2]))] and log.since(3) == []


def test_a_non_finite_number_becomes_null_not_invalid_json():
    text = encode({"type": "segment", "distance": math.nan, "motion": {"rx": [math.inf, 1.0]}})
    assert json.loads(text) == {"type": "segment", "distance": None, "motion": {"rx": [None, 1.0]}}
    assert "NaN" not in text and "Infinity" not in text


def test_keep_leaves_the_events_of_the_types_given_in_their_order():
    log = EventLog()
    log.extend([SEGMENT, {"type": "duplicate", "count": 2, "from_seq": 1, "to_seq": 2},
                {"type": "gap", "from_seq": 3, "to_seq": 7}])
    log.keep(("segment", "gap"))
    assert [kind for kind, _ in log.since(0)] == ["segment", "gap"]
    assert log.to_list()[1] == {"type": "gap", "from_seq": 3, "to_seq": 7}


def test_an_empty_log_stores_as_an_empty_list():
    assert EventLog().to_list() == [] and EventLog().since(0) == []
