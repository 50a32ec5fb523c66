"""BVH read and write for any hierarchy and channel order.

Units are normalised to metres on load; each joint keeps its own channel order for writing.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import quat
from .clip import Clip
from .errors import BVHError
from .skeleton import Skeleton

CMU_UNIT_M = 0.056444  # cgspeed CMU conversion: one unit is (1/0.45)*2.54 cm

_POS = ("Xposition", "Yposition", "Zposition")
_ROT = ("Xrotation", "Yrotation", "Zrotation")


class _Lines:
    """Whitespace-split lines of the hierarchy with 1-based line numbers (CRLF/tabs tolerant)."""

    def __init__(self, text: str, path: str | None):
        self.rows = [(i + 1, ln.split()) for i, ln in enumerate(text.splitlines())]
        self.pos = 0
        self.path = path

    def next(self, expected: str) -> tuple[int, list[str]]:
        while self.pos < len(self.rows):
            num, toks = self.rows[self.pos]
            self.pos += 1
            if toks:
                return num, toks
        last = self.rows[-1][0] if self.rows else 1
        raise BVHError(f"unexpected end of file, expected {expected}", last, self.path)

    def error(self, line: int, msg: str) -> BVHError:
        return BVHError(msg, line, self.path)


def _floats(lines: _Lines, line: int, toks: list[str], n: int, what: str) -> list[float]:
    if len(toks) != n:
        raise lines.error(line, f"expected {n} numbers for {what}, got {len(toks)}")
    try:
        return [float(t) for t in toks]
    except ValueError:
        raise lines.error(line, f"expected numbers for {what}, got {' '.join(toks)!r}") from None


def _parse_hierarchy(lines: _Lines):
    names, parents, offsets, channels, ends = [], [], [], [], {}
    num, toks = lines.next("HIERARCHY")
    if toks[0].upper() != "HIERARCHY":
        raise lines.error(num, f"expected HIERARCHY, got {toks[0]!r}")
    num, toks = lines.next("ROOT")
    if toks[0].upper() != "ROOT" or len(toks) < 2:
        raise lines.error(num, "expected 'ROOT <name>'")
    stack: list[int] = []  # joint indices; -2 marks an End Site block
    pending = (" ".join(toks[1:]), -1, num)
    while True:
        if pending is not None:
            name, parent, decl_line = pending
            pending = None
            num, toks = lines.next("{")
            if toks != ["{"]:
                raise lines.error(num, f"expected '{{' after joint {name!r}")
            num, toks = lines.next("OFFSET")
            if toks[0].upper() != "OFFSET":
                raise lines.error(num, f"expected OFFSET for joint {name!r}")
            off = _floats(lines, num, toks[1:], 3, "OFFSET")
            num, toks = lines.next("CHANNELS")
            if toks[0].upper() != "CHANNELS" or len(toks) < 2:
                raise lines.error(num, f"expected CHANNELS for joint {name!r}")
            try:
                count = int(toks[1])
            except ValueError:
                raise lines.error(num, f"expected a channel count, got {toks[1]!r}") from None
            chans = tuple(toks[2:])
            if count != len(chans):
                raise lines.error(num, f"CHANNELS says {count} but lists {len(chans)} channels")
            for c in chans:
                if c not in _POS and c not in _ROT:
                    raise lines.error(num, f"unknown channel {c!r}")
            rot = [c for c in chans if c in _ROT]
            if len(rot) not in (0, 3) or len(set(rot)) != len(rot):
                raise lines.error(num, "expected three distinct rotation channels (or none)")
            if name in names:
                raise lines.error(decl_line, f"duplicate joint name {name!r}")
            names.append(name)
            parents.append(parent)
            offsets.append(off)
            channels.append(chans)
            stack.append(len(names) - 1)
            continue
        num, toks = lines.next("JOINT, End Site or '}'")
        head = toks[0].upper()
        if head == "JOINT":
            if len(toks) < 2:
                raise lines.error(num, "expected 'JOINT <name>'")
            if not stack or stack[-1] < 0:
                raise lines.error(num, "JOINT outside a joint block")
            pending = (" ".join(toks[1:]), stack[-1], num)
        elif head == "END":
            if not stack or stack[-1] < 0:
                raise lines.error(num, "End Site outside a joint block")
            owner = stack[-1]
            n2, t2 = lines.next("{")
            if t2 != ["{"]:
                raise lines.error(n2, "expected '{' after End Site")
            n2, t2 = lines.next("OFFSET")
            if t2[0].upper() != "OFFSET":
                raise lines.error(n2, "expected OFFSET in End Site")
            ends[owner] = _floats(lines, n2, t2[1:], 3, "End Site OFFSET")
            n2, t2 = lines.next("}")
            if t2 != ["}"]:
                raise lines.error(n2, "expected '}' closing End Site")
        elif toks == ["}"]:
            stack.pop()
            if not stack:
                return names, parents, offsets, channels, ends
        else:
            raise lines.error(num, f"expected JOINT, End Site or '}}', got {toks[0]!r}")


def _read_text(path: Path, max_hierarchy_bytes: int = 1 << 20) -> tuple[str, bytes, int]:
    """Hierarchy text, raw motion bytes, and the line number where MOTION starts.

    The hierarchy must appear within the first MiB: a large file of garbage is rejected
    after reading that much, not after parsing all of it.
    """
    with open(path, "rb") as f:
        head = f.read(max_hierarchy_bytes)
        idx = head.find(b"MOTION")
        if idx < 0:
            if not head.lstrip().upper().startswith(b"HIERARCHY"):
                raise BVHError("expected HIERARCHY at the start of the file", 1, str(path))
            # Parse what we have so structural errors are named by line; else MOTION is missing.
            text = head.decode("utf-8", errors="replace")
            if len(head) < max_hierarchy_bytes:
                return text, b"", -1
            raise BVHError("no MOTION section within the first MiB", None, str(path))
        rest = f.read()
    hierarchy = head[:idx].decode("utf-8", errors="replace")
    motion_line = hierarchy.count("\n") + 1
    return hierarchy, head[idx:] + rest, motion_line


def load_bvh(path: str | os.PathLike, scale: float | None = None, height_m: float | None = None) -> Clip:
    """Read a BVH file into a Clip in metres.

    scale:    metres per file unit (e.g. CMU_UNIT_M); None with height_m=None means
              0.01 when the rig looks like centimetres, else the file's own units.
    height_m: alternatively, the standing height the rig should have.
    """
    path = Path(path)
    try:
        hierarchy, motion, motion_line = _read_text(path)
    except OSError as e:
        raise BVHError(f"cannot read file: {e.strerror or e}", None, str(path)) from None
    lines = _Lines(hierarchy, str(path))
    names, parents, offsets, channels, ends = _parse_hierarchy(lines)
    while lines.pos < len(lines.rows):
        num, toks = lines.rows[lines.pos]
        lines.pos += 1
        if toks:
            raise lines.error(num, f"expected MOTION after the hierarchy, got {toks[0]!r}")
    if motion_line < 0:
        raise BVHError("expected MOTION section after the hierarchy", len(lines.rows), str(path))
    values, frames, frame_time = _parse_motion(motion, motion_line, sum(len(c) for c in channels), str(path))

    offsets_u = np.asarray(offsets, dtype=float)
    skeleton_u = Skeleton(tuple(names), np.asarray(parents), offsets_u, ends, tuple(channels))
    if height_m is not None:
        factor = float(height_m) / max(skeleton_u.height(), 1e-12)
    elif scale is not None:
        factor = float(scale)
    else:
        factor = 1.0
    return _clip_from_channels(skeleton_u, values, frames, 1.0 / frame_time, factor)


def _parse_motion(data: bytes, line0: int, width: int, path: str) -> tuple[np.ndarray, int, float]:
    parts = data.split(b"\n", 3)
    if len(parts) < 3:
        raise BVHError("expected 'Frames:' and 'Frame Time:' after MOTION", line0, path)
    frames_line = parts[1].decode("utf-8", errors="replace").split()
    if len(frames_line) != 2 or frames_line[0].lower() != "frames:":
        raise BVHError("expected 'Frames: <count>'", line0 + 1, path)
    try:
        frames = int(frames_line[1])
    except ValueError:
        raise BVHError(f"expected a frame count, got {frames_line[1]!r}", line0 + 1, path) from None
    time_line = parts[2].decode("utf-8", errors="replace").split()
    if len(time_line) != 3 or [t.lower() for t in time_line[:2]] != ["frame", "time:"]:
        raise BVHError("expected 'Frame Time: <seconds>'", line0 + 2, path)
    try:
        frame_time = float(time_line[2])
    except ValueError:
        raise BVHError(f"expected a frame time, got {time_line[2]!r}", line0 + 2, path) from None
    if not (frame_time > 0 and np.isfinite(frame_time)):
        raise BVHError("frame time must be positive", line0 + 2, path)
    if frames < 1:
        raise BVHError("expected at least one frame", line0 + 1, path)
    body = parts[3] if len(parts) > 3 else b""
    rows = body.split(b"\n")
    while rows and not rows[-1].strip():
        rows.pop()
    rows = [r for r in rows if r.strip()]
    if len(rows) != frames:
        raise BVHError(
            f"expected {frames} frame lines, found {len(rows)}", line0 + 3 + min(len(rows), frames), path
        )
    try:
        values = np.array(b" ".join(rows).split(), dtype=float)
    except ValueError:
        for i, r in enumerate(rows):
            try:
                np.array(r.split(), dtype=float)
            except ValueError:
                bad = next(t for t in r.split() if not _is_float(t))
                raise BVHError(
                    f"expected a number, got {bad.decode(errors='replace')!r}", line0 + 3 + i, path
                ) from None
        raise
    if values.size != frames * width:
        for i, r in enumerate(rows):
            n = len(r.split())
            if n != width:
                raise BVHError(f"expected {width} channel values, got {n}", line0 + 3 + i, path)
    if not np.all(np.isfinite(values)):
        raise BVHError("channel values must be finite numbers", line0 + 3, path)
    return values.reshape(frames, width), frames, frame_time


def _is_float(tok: bytes) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _clip_from_channels(sk: Skeleton, values: np.ndarray, frames: int, fps: float, factor: float) -> Clip:
    joints = sk.num_joints
    local_rot = np.tile(quat.IDENTITY, (frames, joints, 1))
    root_pos = np.tile(sk.offsets[0], (frames, 1))
    translation = None
    col = 0
    for j, chans in enumerate(sk.channels):
        n = len(chans)
        block = values[:, col : col + n]
        col += n
        pos_idx = [i for i, c in enumerate(chans) if c in _POS]
        rot_idx = [i for i, c in enumerate(chans) if c in _ROT]
        if pos_idx:
            p = np.tile(sk.offsets[j], (frames, 1)) if j else np.zeros((frames, 3))
            for i in pos_idx:
                p[:, "XYZ".index(chans[i][0])] = block[:, i]
            if j == 0:
                root_pos = p
            else:
                if translation is None:
                    translation = np.tile(sk.offsets, (frames, 1, 1))
                translation[:, j] = p
        if rot_idx:
            order = "".join(chans[i][0] for i in rot_idx)
            local_rot[:, j] = quat.from_euler(order, block[:, rot_idx])
    skeleton = sk.scaled(factor)
    if translation is not None:
        translation = translation * factor
    return Clip(skeleton, root_pos * factor, local_rot, fps, translation)


def save_bvh(clip: Clip, path: str | os.PathLike, scale: float = 1.0, precision: int = 6) -> None:
    """Write a clip as BVH in each joint's own channel order; lengths are metres / scale."""
    sk = clip.skeleton
    inv = 1.0 / scale
    fmt = f"{{:.{precision}f}}"
    out: list[str] = ["HIERARCHY"]
    children: dict[int, list[int]] = {j: [] for j in range(sk.num_joints)}
    for j in range(1, sk.num_joints):
        children[int(sk.parents[j])].append(j)

    def write(j: int, depth: int) -> None:
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(fmt.format(v * inv) for v in sk.offsets[j]))
        out.append(f"{ind}\tCHANNELS {len(sk.channels[j])} " + " ".join(sk.channels[j]))
        for c in children[j]:
            write(c, depth + 1)
        if j in sk.end_sites:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET " + " ".join(fmt.format(v * inv) for v in sk.end_sites[j]))
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    write(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {clip.num_frames}")
    out.append(f"Frame Time: {1.0 / clip.fps:.8f}")
    columns = []
    for j, chans in enumerate(sk.channels):
        rot = [c for c in chans if c in _ROT]
        euler = quat.to_euler("".join(c[0] for c in rot), clip.local_rot[:, j]) if rot else None
        if j == 0:
            p = clip.root_pos
        elif clip.local_translation is not None:
            p = clip.local_translation[:, j]
        else:
            p = np.broadcast_to(sk.offsets[j], (clip.num_frames, 3))
        for c in chans:
            if c in _POS:
                columns.append(p[:, "XYZ".index(c[0])] * inv)
            else:
                columns.append(euler[:, rot.index(c)])
    table = np.stack(columns, axis=1) if columns else np.zeros((clip.num_frames, 0))
    out.append("")
    text = "\n".join(out[:-1]) + "\n"
    with open(path, "w", newline="\n") as f:
        f.write(text)
        np.savetxt(f, table, fmt=f"%.{precision}f", delimiter=" ")
