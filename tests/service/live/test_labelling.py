"""The labelling loop on a simulated clock: when it publishes feedback."""

from __future__ import annotations

import queue
from collections import Counter, defaultdict

import numpy as np
import pytest

from mdssb import analysis, synthetic, teeth
from service.live.core import SessionCore, SessionSetup
from service.live.labelling import LabellingLoop
from service.live.timing import Busy
from service.live.wire import encode_rows, session_key
from service.tools.rig import rows_of

SESSIONS = 40


class _Owned:
    """The sessions `LabellingLoop` labels, all of them here."""

    def __init__(self, cores):
        self.cores, self.known = cores, {}

    def snapshot(self):
        return dict(self.cores)


@pytest.fixture(scope="module")
def prevalence(fitted, expert_groups):
    return analysis.prevalence_by_movement(
        fitted.sample_labels_, expert_groups, [p.kind for p in fitted.primitives_],
        n_bootstrap=0)


def test_feedback_comes_once_or_twice_a_second_and_not_to_every_session_at_once(
        fitted, prevalence):
    recordings = [synthetic.extraction(tooth, seed=60 + i, duration_s=8)
                  for i, tooth in enumerate((11, 36, 24))]
    rows = [rows_of(e) for e in recordings]
    cores = {}
    for k in range(SESSIONS):
        e, tooth = recordings[k % 3], teeth.tooth(recordings[k % 3].tooth)
        setup = SessionSetup(id=f"session-{k}", tooth=tooth.fdi, group=tooth.group,
                             tooth_name=tooth.name, tooth_frame=e.tooth_frame)
        cores[setup.id] = SessionCore(setup, fitted, prevalence)
    inbox, now, heard = queue.SimpleQueue(), [0.0], defaultdict(list)
    loop = LabellingLoop(inbox, _Owned(cores), lambda session_id, channel, payload, seal:
                         channel == "feedback" and heard[session_id].append(now[0]), Busy(),
                         clock=lambda: now[0])
    for tick in range(700):  # 7 s: every session sends 5 rows every 50 ms, all in step
        now[0] = tick / 100
        if tick % 5 == 0:
            for k, session_id in enumerate(cores):
                inbox.put((session_key(session_id, "samples"),
                           encode_rows(rows[k % 3][tick:tick + 5]), now[0]))
        loop.tick(timeout=0)
    assert set(heard) == set(cores)
    for times in heard.values():
        gaps = np.diff(times)
        assert len(times) >= 5 and gaps.min() >= 0.5 and gaps.max() <= 1.1 + 1e-9
    # The sessions started together, yet no pass speaks to more than a slice of them.
    assert max(Counter(t for times in heard.values() for t in times).values()) < SESSIONS / 2
