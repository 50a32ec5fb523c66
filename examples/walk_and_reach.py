"""Request a walk on which the left hand reaches a target, and print the report.

python examples/walk_and_reach.py --url http://127.0.0.1:8000 [--target X Y Z] [--api-key KEY]
"""

from __future__ import annotations

import argparse
import json
import sys

from motionsplice_client import HandTask, SpliceClient, SpliceClientError, SpliceRequest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="service base URL")
    parser.add_argument("--api-key", default=None, help="API key (default: $MOTIONSPLICE_API_KEY)")
    parser.add_argument(
        "--target",
        nargs=3,
        type=float,
        default=(0.45, 1.3, 2.6),
        metavar=("X", "Y", "Z"),
        help="left-hand target in world metres (Y up, the walk heads +Z)",
    )
    parser.add_argument("--duration", type=float, default=4.0, help="seconds of motion")
    args = parser.parse_args(argv)

    request = SpliceRequest("walk", args.duration, left=HandTask("reach", args.target), on_unreachable="clamp")
    try:
        with SpliceClient(args.url, api_key=args.api_key) as client:
            report = client.splice(request)
    except SpliceClientError as e:
        print(f"splice failed: {e}", file=sys.stderr)
        return 1
    left = report.hands["left"]
    print(f"id: {report.id}")
    print(f"frames: {report.frame_count} at {report.fps:g} fps")
    print(
        f"left hand: reachable={left.reachable} contact at {left.contact_time_s:.3f} s, "
        f"error {left.contact_error_m * 100:.1f} cm"
    )
    print(json.dumps(report.raw, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
