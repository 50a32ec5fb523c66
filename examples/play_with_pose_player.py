"""Play a realtime stream through PosePlayer at a game's tick rate (144 Hz by default) and
print the hand's distance to its target at contact.

    python examples/play_with_pose_player.py --url http://127.0.0.1:8000 [--hz 144]

Frames are received on a thread (as a game's network thread would); the main loop ticks at
--hz and samples the player; the stream's end message reports the contact time and the point
of the hand it is measured at (the palm), which the example computes from the poses it drew.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np
from motionsplice_client import HandTask, PosePlayer, SpliceClient, SpliceClientError, SpliceRequest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="service base URL")
    parser.add_argument("--api-key", default=None, help="API key (default: $MOTIONSPLICE_API_KEY)")
    parser.add_argument("--hz", type=float, default=144.0, help="game tick rate")
    parser.add_argument("--hand", choices=("left", "right"), default="left")
    parser.add_argument("--target", nargs=3, type=float, default=(0.45, 1.3, 2.6), metavar=("X", "Y", "Z"))
    parser.add_argument("--duration", type=float, default=3.0)
    args = parser.parse_args(argv)

    task = HandTask("reach", args.target)
    request = SpliceRequest("walk", args.duration, on_unreachable="clamp", **{args.hand: task})
    client = SpliceClient(args.url, api_key=args.api_key)
    stream = client.stream(request, encoding="binary", pace="realtime", resume=True)
    failure: list[BaseException] = []
    try:
        stream.open()  # header: fps and skeleton
    except SpliceClientError as e:
        print(f"stream failed: {e}", file=sys.stderr)
        return 1
    player = PosePlayer(stream.fps)

    def receive() -> None:
        try:
            for frame in stream:
                player.push(frame, time.monotonic())
        except BaseException as e:  # surfaced on the main thread
            failure.append(e)
        finally:
            player.finish()

    receiver = threading.Thread(target=receive, daemon=True)
    receiver.start()
    tick = 1.0 / args.hz
    next_tick = time.monotonic()
    times, roots, rotations, ticks = [], [], [], 0
    while True:
        now = time.monotonic()
        pose = player.sample(now)
        ticks += 1
        if pose is not None:
            times.append(pose.t)
            roots.append(pose.root_pos)
            rotations.append(pose.local_rot)
        if not receiver.is_alive() and (pose is None or (pose.held and player.finished)):
            break  # the stream ended and playback reached its last frame
        next_tick += tick
        time.sleep(max(0.0, next_tick - time.monotonic()))
    receiver.join()
    client.close()
    if failure:
        print(f"stream failed: {failure[0]}", file=sys.stderr)
        return 1
    report = stream.report.hands[args.hand]
    target = np.asarray(report.aimed_target if report.aimed_target is not None else args.target)
    times_arr = np.asarray(times)
    # The point the service measures contact at (the palm), from the poses as the game drew them.
    hands = report.effector.position(stream.skeleton, np.asarray(roots), np.asarray(rotations))
    # The hand as drawn at the contact instant: between the two ticks around it.
    after = int(np.clip(np.searchsorted(times_arr, report.contact_time_s), 1, len(times_arr) - 1))
    t0, t1 = times_arr[after - 1], times_arr[after]
    u = 0.0 if t1 <= t0 else float(np.clip((report.contact_time_s - t0) / (t1 - t0), 0.0, 1.0))
    hand_at_contact = hands[after - 1] + u * (hands[after] - hands[after - 1])
    distance = float(np.linalg.norm(hand_at_contact - target))
    print(
        f"ticks: {ticks} at {args.hz:g} Hz; samples extrapolated {player.samples_extrapolated}, "
        f"held {player.samples_held}; stale frames dropped {player.frames_dropped_stale}"
    )
    print(f"playback delay: {player.delay_s * 1000:.1f} ms")
    print(
        f"contact at {report.contact_time_s:.3f} s (ticks at {t0:.3f} and {t1:.3f} s): "
        f"hand {distance * 100:.1f} cm from its target (server measured "
        f"{report.contact_error_m * 100:.1f} cm)"
    )
    print(f"distance_at_contact_m={distance:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
