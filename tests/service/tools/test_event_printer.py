"""What `mdssb replay` and `mdssb demo` print of a live session: in time order, by name."""

import io

from service.tools.replay import EventPrinter


def segment(k):
    return {"type": "segment", "segment": k, "t_start": 100.0 + k, "t_end": 101.0 + k,
            "cluster": 3}


def test_lines_come_out_in_session_time_order_with_names_and_units():
    out = io.StringIO()
    printer = EventPrinter(100.0, out, progress_every_s=5.0, hold_s=3.0)
    events = [segment(k) for k in range(6)]
    # An instance is reported a window after it ended: after the window at 6 s.
    events.append({"type": "primitive", "primitive": 0, "kind": "twist", "name": "twist 1",
                   "t_start": 102.0, "t_end": 105.0})
    events += [segment(k) for k in range(6, 12)]
    events.append({"type": "feedback", "seconds": 10.0, "new": True,
                   "summary": "You twist for 30% of your motion; the experts for 40-60%."})
    events.append({"type": "feedback", "seconds": 11.0, "new": False,
                   "summary": "Still less twisting ..."})
    for event in events:
        printer(event)
    printer.flush()
    lines = out.getvalue().splitlines()
    assert lines == [
        "    5.0 s  5 windows of motion labelled",
        "    5.0 s  twist 1 (twist), from 2.0 s to 5.0 s",
        "   10.0 s  10 windows of motion labelled",
        "   10.0 s  feedback: You twist for 30% of your motion; the experts for 40-60%.",
    ]
    times = [float(line.split()[0]) for line in lines]
    assert times == sorted(times)
    assert printer.segments == 12
