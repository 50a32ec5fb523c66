"""`motionsplice <subcommand>`: command-line edge of the library.

Each subcommand is two small functions, registered with `@subcommand`:

    def _splice_arguments(parser): parser.add_argument(...)

    @subcommand("splice", "splice actions onto locomotion", _splice_arguments)
    def _splice(args) -> int: ...

Heavy imports (the server, the built-in generator) stay inside the functions, so
`motionsplice info` starts fast.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from motionsplice.errors import MotionspliceError, UnreachableTargetError


@dataclass(frozen=True)
class Subcommand:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


SUBCOMMANDS: dict[str, Subcommand] = {}


def subcommand(name: str, help: str, add_arguments: Callable[[argparse.ArgumentParser], None] = lambda p: None):
    """Register the decorated `run(args) -> exit code` as `motionsplice <name>`."""

    def register(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
        SUBCOMMANDS[name] = Subcommand(name, help, add_arguments, run)
        return run

    return register


# -- info ---------------------------------------------------------------------------------------


def _root_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--root",
        default=os.environ.get("MOTIONSPLICE_DATA_ROOT") or None,
        help="manifest: folder its clip paths are relative to, replacing its `root` "
        "(default: $MOTIONSPLICE_DATA_ROOT, as for serve)",
    )


def _info_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "path", nargs="?", default=None, help="a .bvh clip, a .toml database manifest, or 'builtin' (default)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    _root_argument(parser)
    units = parser.add_mutually_exclusive_group()
    units.add_argument("--scale", type=float, default=None, help="BVH: metres per file unit")
    units.add_argument("--height-m", type=float, default=None, help="BVH: scale to this standing height")
    units.add_argument("--units", default=None, choices=("m", "cm", "mm", "in", "cmu"), help="BVH: the file's unit")
    parser.add_argument(
        "--frames", type=int, nargs=2, metavar=("START", "STOP"), default=None, help="BVH: frames [START, STOP)"
    )


def bvh_summary(
    path: str | Path,
    scale: float | None = None,
    height_m: float | None = None,
    frames: Sequence[int] | None = None,
    units: str | None = None,
) -> dict:
    """Joints, frames, fps, duration, units, standing height, speed and foot contacts of one BVH file."""
    from motionsplice.core.body_partition import canonical_joint_names, partition_skeleton, partition_summary
    from motionsplice.core.bvh import load_bvh_with_units
    from motionsplice.core.clip import as_method_rig
    from motionsplice.core.footsteps import detect_foot_contacts
    from motionsplice.core.stature import measured_standing_height, rig_height
    from motionsplice.data.database import ground_speed_mps

    clip, unit = load_bvh_with_units(path, scale=scale, height_m=height_m, units=units, guess_units=True)
    total = clip.num_frames
    start, stop = (0, total) if frames is None else frames
    if not 0 <= start < stop <= total:
        raise MotionspliceError(f"frames [{start}, {stop}) outside the file's {total} frames")
    clip = as_method_rig(clip.slice(start, stop))
    canonical = canonical_joint_names(clip.skeleton)
    renamed = canonical.names != clip.skeleton.names
    clip = clip.with_(skeleton=canonical)
    partition = partition_skeleton(clip.skeleton)
    contacts = detect_foot_contacts(clip, partition) if clip.num_frames >= 3 else None
    height, how = rig_height(clip, partition)
    return {
        "file": str(path),
        "joints": clip.skeleton.num_joints,
        "joint_names": list(clip.skeleton.names),
        "renamed_to_canonical": renamed,
        "frames": clip.num_frames,
        "file_frames": total,
        "first_frame": start,
        "fps": round(clip.fps, 4),
        "duration_s": round(clip.duration_s, 4),
        "unit": unit,
        "height_m": round(height, 4),
        "height_from": how,
        "standing_height_m": round(measured_standing_height(clip, partition), 4),
        "speed_mps": round(ground_speed_mps(clip, loopable=False), 4),
        "partition": partition_summary(clip.skeleton, partition),
        "contacts": None if contacts is None else contacts.to_dict(),
    }


def _print_bvh(info: dict) -> None:
    print(f"{info['file']}")
    print(
        f"  joints    {info['joints']}" + ("  (renamed to canonical CMU names)" if info["renamed_to_canonical"] else "")
    )
    print(f"  frames    {info['frames']} of {info['file_frames']} (from frame {info['first_frame']})")
    print(f"  fps       {info['fps']:g}")
    print(f"  duration  {info['duration_s']:.3f} s")
    print(f"  units     {info['unit']}")
    print(f"  height    {info['height_m']:.3f} m ({info['height_from']}); standing in the motion "
          f"{info['standing_height_m']:.3f} m")  # fmt: skip
    print(f"  speed     {info['speed_mps']:.2f} m/s (root over the ground)")
    part = info["partition"]
    print(f"  hands     {part['left_hand']} / {part['right_hand']}; feet {part['left_foot']} / {part['right_foot']}")
    c = info["contacts"]
    if c:
        for side in ("left", "right"):
            spans = ", ".join(f"{a}-{b}" for a, b in c[side]) or "none"
            print(f"  {side:5s} foot contacts ({len(c[side])}): {spans}")


def database_report(db) -> dict:
    """`MotionDatabase.summary` plus what a new user checks first: the partition per layer; per
    locomotion its units, standing height and speed (the database rig's and a splice's at the
    default 1.75 m); per action and hand its examples and goal hull (volume, bounds, thickness);
    and warnings for hulls that cannot be built or are slivers."""
    import numpy as np

    from motionsplice.core.body_partition import partition_summary
    from motionsplice.core.stature import measured_standing_height
    from motionsplice.method.request import Character
    from motionsplice.method.splicer import Splicer

    summary = db.summary()
    summary["partition"] = partition_summary(db.skeleton, db.partition)
    to_default = Character().height_m / db.standing_height_m()
    for lid, loco in db.locomotion.items():
        summary["locomotion"][lid].update(
            units=loco.units,
            standing_height_m=round(measured_standing_height(loco.clip, db.partition), 4),
            splice_speed_mps=round(loco.speed_mps * to_default, 4),
        )
    warnings: list[str] = []
    splicer = Splicer(db)
    for hand, actions in summary["actions"].items():
        for aid, act in actions.items():
            try:
                space = splicer.action_space(hand, aid)
            except MotionspliceError as err:
                act["hull"] = None
                warnings.append(f"{hand} {aid}: no goal hull ({err}); targets cannot be aimed at")
                continue
            act["hull"] = {
                "vertices": space.num_vertices,
                "volume_m3": round(space.volume_m3, 6),
                "bounds_m": [[round(float(v), 4) for v in row] for row in space.bounds],
                "thickness_m": round(space.thickness_m, 4),
            }
            extent = float(np.max(space.bounds[1] - space.bounds[0]))
            if space.thickness_m < SLIVER_THICKNESS_M or space.thickness_m < SLIVER_SHARE * extent:
                warnings.append(
                    f"{hand} {aid}: goal hull is a sliver ({space.thickness_m * 100:.1f} cm thick, "
                    f"{extent * 100:.0f} cm long): targets off it are out of reach; add examples that spread it"
                )
    summary["warnings"] = warnings
    return summary


# A goal hull thinner than this, or than this share of its length, is a sliver.
SLIVER_THICKNESS_M = 0.05
SLIVER_SHARE = 0.1


def _print_database(summary: dict) -> None:
    print(f"database {summary['name']!r}: {summary['joints']} joints, {summary['fps']:g} fps, "
          f"standing height {summary['height_m']:.3f} m, {summary['two_handed']} two-handed samples")  # fmt: skip
    part = summary.get("partition")
    if part:
        print("partition")
        for layer in ("lower", "trunk", "left_arm", "right_arm"):
            print(f"  {layer:9s} ({len(part[layer]):2d}) {_shortened(part[layer], 12)}")
        keys = ("pelvis", "head", "left_hand", "right_hand", "left_foot", "right_foot")
        print("  joints    " + ", ".join(f"{k} {part[k]}" for k in keys))
    print("locomotion")
    for lid, loco in summary["locomotion"].items():
        c = loco["contacts"]
        print(
            f"  {lid:18s} {loco['frames']:5d} frames {loco['duration_s']:7.3f} s  "
            f"{'loop' if loco['loopable'] else 'once'}  {loco['speed_mps']:.2f} m/s  "
            f"contacts L{len(c['left'])} R{len(c['right'])}"
        )
        if "standing_height_m" in loco:
            print(
                f"  {'':18s} stands {loco['standing_height_m']:.3f} m; a splice at 1.75 m travels "
                f"{loco['splice_speed_mps']:.2f} m/s" + (f"; units: {loco['units']}" if loco["units"] else "")
            )
    print("actions")
    for hand, actions in summary["actions"].items():
        for aid, act in actions.items():
            examples = act["examples"]
            apexes = _shortened([f"{e['apex_frame']}/{e['frames']}" for e in examples])
            print(f"  {hand:5s} {aid:12s} {act['kind']:6s} {len(examples)} examples (apex/frames): {apexes}")
            print(f"        sources: {_shortened([e['source'] for e in examples], 4)}")
            hull = act.get("hull")
            if hull:
                (x0, y0, z0), (x1, y1, z1) = hull["bounds_m"]
                print(
                    f"        hull: {hull['vertices']} apexes, {hull['volume_m3'] * 1e3:.2f} litres, "
                    f"{hull['thickness_m'] * 100:.1f} cm thick, x {x0:.2f}..{x1:.2f} y {y0:.2f}..{y1:.2f} "
                    f"z {z0:.2f}..{z1:.2f} m"
                )
    for warning in summary.get("warnings", []):
        print(f"warning: {warning}")


def _shortened(items: list[str], keep: int = 8) -> str:
    """The first `keep` items joined, and how many more there are."""
    text = ", ".join(items[:keep])
    return text + (f", ... ({len(items) - keep} more)" if len(items) > keep else "")


@subcommand("info", "summarise a BVH clip, a database manifest or the built-in database", _info_arguments)
def _info(args: argparse.Namespace) -> int:
    path = args.path
    if path is not None and path != "builtin" and Path(path).suffix.lower() == ".bvh":
        info = bvh_summary(path, args.scale, args.height_m, args.frames, args.units)
        if args.json:
            print(json.dumps(info, indent=1))
        else:
            _print_bvh(info)
        return 0
    from motionsplice.data.sources import load_database

    summary = database_report(load_database(path, root=args.root))
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        _print_database(summary)
    return 0


# -- serve --------------------------------------------------------------------------------------


def _serve_arguments(parser: argparse.ArgumentParser) -> None:
    from motionsplice.server.__main__ import add_serve_arguments

    add_serve_arguments(parser)


@subcommand("serve", "run the HTTP/websocket service (MOTIONSPLICE_* settings: docs/protocol.md)", _serve_arguments)
def _serve(args: argparse.Namespace) -> int:
    from motionsplice.server.__main__ import serve

    serve(args.host, args.port, args.data, args.workers)  # ServeError: see main()
    return 0


# -- splice -------------------------------------------------------------------------------------


def _splice_arguments(parser: argparse.ArgumentParser) -> None:
    hand_help = "ACTION[:X,Y,Z][@CONTACT_S]: an action id, optionally a world target (metres) and a contact time"
    parser.add_argument("--locomotion", required=True, help="locomotion id (see `motionsplice info`)")
    parser.add_argument("--duration", type=float, default=None, help="seconds (default 4)")
    parser.add_argument("--left", default=None, metavar="SPEC", help="left hand: " + hand_help)
    parser.add_argument("--right", default=None, metavar="SPEC", help="right hand: " + hand_help)
    parser.add_argument("--data", default=None, help="a .toml manifest or .npz archive (default: built-in database)")
    _root_argument(parser)
    parser.add_argument("--height", type=float, default=None, help="character height in metres (default 1.75)")
    parser.add_argument("--start", default=None, metavar="X,Y,Z", help="start position, metres (default 0,0,0)")
    parser.add_argument("--heading", type=float, default=None, help="start heading, degrees; 0 faces +Z")
    parser.add_argument("--clamp", action="store_true", help="clamp unreachable targets instead of failing")
    parser.add_argument(
        "--units",
        choices=("m", "cm"),
        default="m",
        help="BVH length unit: metres (default; Blender: import at scale 1.0) or centimetres (scale 0.01)",
    )
    parser.add_argument("-o", "--output", default=None, help="write the motion as BVH here (Y up, +Z forward)")


def _xyz(text: str, what: str) -> tuple[float, float, float]:
    from motionsplice.errors import RequestError

    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise RequestError(f"{what} must be X,Y,Z numbers, got {text!r}") from None
    if len(values) != 3:
        raise RequestError(f"{what} must be 3 numbers X,Y,Z, got {text!r}")
    return values  # type: ignore[return-value]


def parse_hand_spec(spec: str | None, hand: str):
    """'reach:0.45,1.3,2.0@1.5' -> HandTask('reach', target, contact_time_s=1.5); None -> None."""
    from motionsplice.errors import RequestError
    from motionsplice.method.request import HandTask

    if spec is None:
        return None
    contact = None
    if "@" in spec:
        spec, _, when = spec.partition("@")
        try:
            contact = float(when)
        except ValueError:
            raise RequestError(f"--{hand}: contact time after '@' must be seconds, got {when!r}") from None
    action, _, target = spec.partition(":")
    if not action:
        raise RequestError(f"--{hand}: missing action id in {spec!r}")
    xyz = _xyz(target, f"--{hand} target") if target else None
    return _validated(HandTask, f"--{hand}", action=action, target=xyz, contact_time_s=contact)


def _validated(cls, what: str, **fields):
    """cls(**fields) with only the fields given (None: the schema's default); RequestError naming what is wrong."""
    from pydantic import ValidationError

    from motionsplice.errors import RequestError

    try:
        return cls(**{k: v for k, v in fields.items() if v is not None})
    except ValidationError as e:
        problems = "; ".join(f"{'.'.join(map(str, err['loc'])) or what}: {err['msg']}" for err in e.errors())
        raise RequestError(f"{what}: {problems}") from None


def splice_request_from_args(args: argparse.Namespace):
    """The library's SpliceRequest from the command line (unset options keep the schema's defaults)."""
    from motionsplice.method.request import Character, SpliceRequest, StartPose

    start = _validated(
        StartPose, "--start/--heading", position=args.start and _xyz(args.start, "--start"), heading_deg=args.heading
    )
    return _validated(
        SpliceRequest,
        "request",
        locomotion=args.locomotion,
        duration_s=args.duration,
        start=start,
        character=_validated(Character, "--height", height_m=args.height),
        left=parse_hand_spec(args.left, "left"),
        right=parse_hand_spec(args.right, "right"),
        on_unreachable="clamp" if args.clamp else "error",
    )


@subcommand(
    "splice", "splice hand actions onto a locomotion; print the report as JSON, optionally write BVH", _splice_arguments
)
def _splice(args: argparse.Namespace) -> int:
    from motionsplice.core.bvh import save_bvh
    from motionsplice.data.sources import load_database
    from motionsplice.method.splicer import Splicer

    request = splice_request_from_args(args)
    db = load_database(args.data, root=args.root)
    result = Splicer(db).splice(request)
    if args.output:
        save_bvh(result.clip, args.output, scale=1.0 if args.units == "m" else 0.01)
        result.report["bvh"] = {"path": str(args.output), "units": args.units}
    print(json.dumps(result.report, indent=1))
    return 0


# -- bake -----------------------------------------------------------------------------------------


def _bake_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", help="path of the .npz archive to write")
    parser.add_argument("--data", default=None, help="a .toml manifest to bake instead of the built-in database")
    _root_argument(parser)


@subcommand("bake", "write a database (built-in by default) as a .npz archive the server loads fast", _bake_arguments)
def _bake(args: argparse.Namespace) -> int:
    from motionsplice.data.archive import save_database
    from motionsplice.data.sources import load_database
    from motionsplice.method.splicer import PRECOMPUTATION_TYPES, Splicer

    db = load_database(args.data, root=args.root)
    # the splicer's precomputation beside it: a server starting from the archive skips that work
    try:
        extras = {"splicer": Splicer(db).precomputation()}
    except MotionspliceError as e:  # a database no splicer serves (no locomotion) still bakes
        print(f"motionsplice bake: no splicer precomputation: {e}", file=sys.stderr)
        extras = {}
    save_database(db, args.out, extras=extras, extra_types=PRECOMPUTATION_TYPES)
    what = "and its splicer precomputation " if extras else ""
    print(f"baked database {db.name!r} {what}to {args.out}")
    return 0


# -- entry point --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="motionsplice", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for sub in SUBCOMMANDS.values():
        p = subparsers.add_parser(sub.name, help=sub.help, description=sub.help)
        sub.add_arguments(p)
        p.set_defaults(run=sub.run)
    return parser


# 128 + SIGPIPE: what a shell reports for a tool whose reader went away (`| head`)
EXIT_BROKEN_PIPE = 141


def main(argv: Sequence[str] | None = None) -> int:
    """Run a subcommand; errors become one line on stderr and an exit code, never a traceback."""
    from motionsplice.server.__main__ import ServeError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "run", None):
        parser.print_help()
        return 2
    try:
        code = int(args.run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return code
    except BrokenPipeError:
        # Nothing more to say to a reader that left. Point stdout at /dev/null so the
        # interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except ServeError as err:
        print(f"motionsplice {args.command}: error: {err}", file=sys.stderr)
        return err.exit_code
    except UnreachableTargetError as err:
        # the library's hint names the API's field; on the command line it is a flag
        hint = str(err).replace(
            '(send "on_unreachable": "clamp" to aim at it instead)', "(pass --clamp to aim at it instead)"
        )
        print(f"motionsplice {args.command}: error: {hint}", file=sys.stderr)
        return 1
    except MotionspliceError as err:
        print(f"motionsplice {args.command}: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
