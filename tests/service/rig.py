"""A rig process for the end-to-end tests (`service.tools.rig.Rig` in a process of its own)::

    python tests/service/rig.py --endpoint tcp/127.0.0.1:7447 --session ID \
        [--token TOKEN] --tooth 11 --seed 7 --duration 20 --speed 1 --batch 5 --out result.json \
        --end-url http://127.0.0.1:8000/v1/sessions/ID/end

It streams a synthetic recording as ``mdssb.sample.v1`` rows (``--speed 1`` is real
time at 100 Hz, 0 is as fast as it can), listens to the session's labels and
feedback keys, and writes what it sent and received (with arrival times) as JSON.
With ``--ros POSE_KEY,WRENCH_KEY`` (one session) it is a rig on ROS 2 behind Zenoh's
ROS 2 bridge instead: the recording's pose and a ``--wrench-hz`` wrench as CDR
messages, one put each on those keys (`service.tools.rig.ros_messages`).
"""

from __future__ import annotations

import argparse
import json
import threading
import time

from service.tools.rig import Rig, ros_messages, rows_of


def main() -> None:
    import httpx

    from mdssb import synthetic

    parser = argparse.ArgumentParser()
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--session", required=True, action="append")
    parser.add_argument("--tooth", type=int, default=11)
    parser.add_argument("--token", action="append", default=[],
                        help="the token of the --session of the same position: seals")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--batch", type=int, default=5)
    parser.add_argument("--first-seq", type=int, default=0)
    parser.add_argument("--linger", type=float, default=3.0,
                        help="seconds to keep listening after the last sample")
    parser.add_argument("--end-url", action="append", default=[],
                        help="POST here after the last sample (ends a session over REST)")
    parser.add_argument("--bearer", help="the token the --end-url requests send")
    parser.add_argument("--ros", help="POSE_KEY,WRENCH_KEY: send ROS 2 messages there")
    parser.add_argument("--wrench-hz", type=float, default=1000.0)
    parser.add_argument("--pose-type", default="geometry_msgs/msg/PoseStamped")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    e = synthetic.extraction(args.tooth, seed=args.seed, duration_s=args.duration)
    rows = rows_of(e)[args.first_seq:]
    rig = Rig(args.endpoint)
    try:
        for session_id, token in zip(args.session, args.token, strict=False):
            rig.seal(session_id, token)
        for session_id in args.session:
            rig.listen(session_id)
            rig.publisher(session_id)
        sent = {}
        if args.ros:
            keys = dict(zip(("pose", "wrench"), args.ros.split(","), strict=True))
            messages = ros_messages(e, wrench_hz=args.wrench_hz, pose_type=args.pose_type)
            rows[:, 1] = [ns / 1e9 for ns, _ in messages["pose"]]  # the stamps, as t

            def stream(s):
                sent[s] = rig.stream_ros(keys, messages, args.speed)["pose"]
        else:
            def stream(s):
                sent[s] = rig.stream(s, rows, args.batch, args.speed)
        threads = [threading.Thread(target=stream, args=(s,)) for s in args.session]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        headers = {"Authorization": f"Bearer {args.bearer}"} if args.bearer else {}
        for url in args.end_url:
            httpx.post(url, timeout=30, headers=headers).raise_for_status()
        time.sleep(args.linger)
        result = {s: {"sent": sent[s], "t": rows[:, 1].tolist(),
                      "labels": rig.events(s), "feedback": rig.events(s, "feedback")}
                  for s in args.session}
    finally:
        rig.close()
    with open(args.out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
