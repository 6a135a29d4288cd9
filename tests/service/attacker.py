"""A hostile Zenoh peer, in a process of its own, for the flood test and benchmark::

    python tests/service/attacker.py --endpoint tcp/127.0.0.1:7447 \
        --session ID [--session ID ...] --messages 400 --size 262144 --after 2 --hold 20

It connects twice in client mode like any rig: one session subscribes to ``mdssb/**``
and never reads what comes (its callback blocks, so Zenoh stops taking from the socket
and the service's link to it fills); ``--after`` seconds later, the other puts
``--messages`` junk payloads of ``--size`` bytes, alternately on the named sessions'
samples keys and on keys of sessions that do not exist, as fast as Zenoh takes them. It
stays connected ``--hold`` seconds in all, prints what it did as JSON and exits without
closing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import uuid

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import zenoh  # noqa: E402

from service.live.transport import zenoh_config  # noqa: E402
from service.live.wire import session_key  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--session", action="append", default=[])
    parser.add_argument("--messages", type=int, default=400)
    parser.add_argument("--size", type=int, default=256 * 1024)
    parser.add_argument("--after", type=float, default=2.0)
    parser.add_argument("--hold", type=float, default=20.0)
    args = parser.parse_args()
    started = time.monotonic()
    never = threading.Event()
    config = zenoh_config("client", [], [args.endpoint])
    # Two sessions, as two peers: the flood must not wait for the stalled callback.
    listener, session = zenoh.open(config), zenoh.open(config)
    # A callback that never returns: Zenoh's reader for this link stops, so everything
    # sent to this peer piles up in the sender's queue for it.
    stalled = listener.declare_subscriber("mdssb/**", lambda sample: never.wait())
    time.sleep(args.after)
    junk = os.urandom(args.size)
    keys = [session_key(s, "samples") for s in args.session] or []
    flood_started = time.monotonic()
    for i in range(args.messages):
        key = keys[i % len(keys)] if keys and i % 2 == 0 else session_key(
            str(uuid.uuid4()), "samples")
        # BLOCK: every message of the flood arrives, none is dropped on the way out.
        session.put(key, junk, congestion_control=zenoh.CongestionControl.BLOCK)
    flood_s = time.monotonic() - flood_started
    time.sleep(max(0.0, args.hold - (time.monotonic() - started)))
    print(json.dumps({"messages": args.messages, "bytes": args.messages * args.size,
                      "flood_s": round(flood_s, 3)}), flush=True)
    # Gone as a crashed peer goes: closing would wait for the callback that never returns.
    del stalled
    os._exit(0)


if __name__ == "__main__":
    main()
