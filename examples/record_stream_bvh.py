"""Stream a splice over the websocket and record it to a BVH file (centimetres, ZYX channels).

python examples/record_stream_bvh.py --url http://127.0.0.1:8000 --out walk_reach.bvh
"""

from __future__ import annotations

import argparse
import sys

from motionsplice_client import HandTask, SpliceClient, SpliceClientError, SpliceRequest
from motionsplice_client.bvh_writer import write_bvh


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="service base URL")
    parser.add_argument("--api-key", default=None, help="API key (default: $MOTIONSPLICE_API_KEY)")
    parser.add_argument("--out", default="recording.bvh", help="BVH file to write")
    parser.add_argument("--encoding", choices=("binary", "json"), default="binary")
    parser.add_argument("--pace", choices=("realtime", "asap"), default="asap")
    parser.add_argument("--units", choices=("cm", "m"), default="cm", help="BVH length unit")
    parser.add_argument("--target", nargs=3, type=float, default=(0.45, 1.3, 2.6), metavar=("X", "Y", "Z"))
    args = parser.parse_args(argv)

    request = SpliceRequest("walk", 4.0, left=HandTask("reach", args.target), on_unreachable="clamp")
    try:
        with SpliceClient(args.url, api_key=args.api_key) as client:
            stream = client.stream(request, encoding=args.encoding, pace=args.pace, resume=True)
            frames = list(stream)
    except SpliceClientError as e:
        print(f"stream failed: {e}", file=sys.stderr)
        return 1
    path = write_bvh(args.out, stream.skeleton, frames, stream.fps, units=args.units)
    missing = stream.frame_count - len(frames)
    print(
        f"wrote {len(frames)} frames of {len(stream.skeleton.joints)} joints to {path} "
        f"({args.units}; {missing} frames missing, {stream.resumes} reconnects)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
