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
                   "sentences": ["For this tooth the recommended movement is twisting.",
                                 "30% of your motion matches twisting."],
                   "summary": "30% of your motion matches twisting."})
    events.append({"type": "feedback", "seconds": 11.0, "new": False,
                   "summary": "Still less twisting ..."})
    # Problems with the samples: at the time of the latest window, in a person's words.
    events.append({"type": "gap", "from_seq": 1200, "to_seq": 1209})
    events.append({"type": "duplicate", "count": 5})
    events.append({"type": "rejected", "count": 1, "reasons": ["seq 7: t is NaN"]})
    events += [segment(k) for k in range(12, 16)]
    # The final report is left to the summary printed once at the end.
    events.append({"type": "feedback", "seconds": 16.0, "new": True, "final": True,
                   "summary": "16 s of motion were labelled."})
    for event in events:
        printer(event)
    printer.flush()
    lines = out.getvalue().splitlines()
    assert lines == [
        "    5.0 s  5 windows of motion labelled",
        "    5.0 s  twist 1, from 2.0 s to 5.0 s",
        "   10.0 s  10 windows of motion labelled",
        "   10.0 s  advice: For this tooth the recommended movement is twisting.",
        "   10.0 s  feedback: 30% of your motion matches twisting.",
        "   12.0 s  gap: samples 1200-1209 did not arrive",
        "   12.0 s  5 samples arrived twice (dropped)",
        "   12.0 s  1 sample refused: seq 7: t is NaN",
        "   15.0 s  15 windows of motion labelled",
    ]
    times = [float(line.split()[0]) for line in lines]
    assert times == sorted(times)
    assert printer.segments == 16
