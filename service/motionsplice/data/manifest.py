"""TOML manifests: a user's BVH folders as a motion database (`load_manifest`)."""

from __future__ import annotations

import itertools
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from motionsplice.core.body_partition import BodyPartition
from motionsplice.core.clip import Clip
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.database import (
    ACTION_KINDS,
    EFFECTOR_KINDS,
    HANDS,
    Action,
    ActionExample,
    Locomotion,
    MotionDatabase,
    ground_speed_mps,
)
from motionsplice.errors import ManifestError, MotionDataError, MotionspliceError

# == manifests =================================================================================
#
# A manifest is TOML; paths are relative to the manifest's folder, or to `root` (itself relative
# to the manifest's folder, environment variables expanded), or to the root passed to
# load_manifest (which wins). Frame numbers are the file's own (its frame rate, frame 0 = the
# first MOTION frame); ranges are half-open [start, stop) like Python slices.
#
#   name = "cmu-subset"               # required
#   root = "../../../shared/mocap/cmu"  # optional
#   scale = 0.056444                  # metres per file unit; or units = "cm" (m, cm, mm, in, cmu);
#                                     # or height_m = 1.75 (each clip scaled to that standing height:
#                                     # its rest pose's if upright, else measured in its motion);
#                                     # default: units guessed from the standing height. An entry's
#                                     # own scale / units / height_m replaces the manifest's.
#   fps = 60                          # database rate (default 60)
#   retarget = true                   # clips with the reference rig's topology are put on its
#                                     # skeleton (rotations kept, root translation scaled by leg length)
#   reference = "walk"                # locomotion id whose rig is the database skeleton (default: first)
#   [partition]                       # optional overrides for body_partition.partition_skeleton
#   left_hand = "LeftHand"
#
#   [[locomotion]]
#   id = "walk"; file = "16_21.bvh"; frames = [1, 313]
#   loop = true                       # trim to the most seamless gait cycle (closed: last = next first)
#   cycle = [23, 141]                 # optional explicit cycle [first, last] in file frames (needs loop)
#
#   [[actions]]
#   id = "punch"; hand = "right"; kind = "punch"; file = "143_23.bvh"; frames = [1, 815]
#   apex = [137, 313]                 # optional apex frames (file frames); detected when absent
#   mirror = true                     # also register the mirror image for the other hand
#   window_s = 1.0                    # optional: an example spans at most this before/after its apex
#   tempo_range = [0.85, 1.15]        # optional: how far the splice may slow down / speed up the
#                                     # captured tempo (default by kind: reach 0.5-2, punch and
#                                     # knock 0.85-1.15, drink and other 0.75-1.25)
#   effector = "palm"                 # optional: palm (default) | wrist | fingertip meets the target
#
#   [[actions]]                       # many takes: `files` instead of `file` (one of the two)
#   id = "reach"; hand = "right"; kind = "reach"; mirror = true
#   files = ["reach/*.bvh",           # glob patterns (sorted; each must match a file) and paths;
#            {file = "reach/r07.bvh", frames = [10, 200], apex = [88], mirror = false}]
#                                     # a table gives one file its own frames / apex / mirror
#                                     # (replacing the glob's entry for that file); `frames` and
#                                     # `apex` are per file only, `mirror` is the entry's default
#
# Each apex gives one example, split from the clip around it (see split_examples); with
# `files`, apexes are detected per file.

_UNIT_KEYS = ("scale", "height_m", "units")
_TOP_KEYS = {"name", "root", "scale", "height_m", "units", "fps", "retarget", "reference", "partition",
             "locomotion", "actions", "description"}  # fmt: skip
_LOCO_KEYS = {"id", "file", "frames", "loop", "cycle", "scale", "height_m", "units", "description"}
_ACTION_KEYS = {"id", "hand", "kind", "file", "files", "frames", "apex", "mirror", "window_s", "scale", "height_m",
                "units", "tempo_range", "effector",
                "description"}  # fmt: skip


def _fail(where: str, message: str) -> ManifestError:
    return ManifestError(f"{where}: {message}")


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _fail(where, f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _typed(table: dict, key: str, types, where: str, default=None, required: bool = False):
    if key not in table:
        if required:
            raise _fail(where, f"missing required key {key!r}")
        return default
    value = table[key]
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise _fail(where, f"{key!r} must be {types}, got {value!r}")
    if not isinstance(value, types):
        raise _fail(where, f"{key!r} has the wrong type: {value!r}")
    return value


_TAKE_KEYS = {"file", "frames", "apex", "mirror"}


def _relative_to(base: Path) -> str:
    """Where clip paths were looked for, and how to point elsewhere (for not-found errors)."""
    return (
        f"clip paths are relative to {str(base)!r}: the manifest's `root`, or --root / "
        "MOTIONSPLICE_DATA_ROOT when given"
    )


def _takes(entry: dict, where: str, base: Path) -> list[dict]:
    """An action's files as one table per take ({"file", "frames", "apex", "mirror"}).

    `file` gives one take with the entry's own frames/apex/mirror; `files` gives paths, glob
    patterns (relative to base, sorted) and tables with per-file settings.
    """
    if ("file" in entry) == ("files" in entry):
        raise _fail(where, "give 'file' (one take) or 'files' (a list of takes), exactly one")
    if "file" in entry:
        _typed(entry, "file", str, where, required=True)
        return [{k: entry[k] for k in _TAKE_KEYS if k in entry}]
    for key in ("frames", "apex"):
        if key in entry:
            raise _fail(where, f"'{key}' is per file with 'files': write {{file = ..., {key} = [...]}} in the list")
    items = entry["files"]
    if not isinstance(items, list) or not items:
        raise _fail(where, f"'files' must be a non-empty list of paths, glob patterns or tables, got {items!r}")
    mirror = entry.get("mirror", False)
    takes: dict[str, dict] = {}  # by path: a table replaces the glob's entry for its file
    explicit: list[dict] = []
    for k, item in enumerate(items):
        if isinstance(item, str):
            if any(c in item for c in "*?["):
                matches = sorted(p for p in base.glob(item) if p.is_file())
                if not matches:
                    raise _fail(where, f"files[{k}]: pattern {item!r} matches no file ({_relative_to(base)})")
                for path in matches:
                    rel = path.relative_to(base).as_posix()
                    takes.setdefault(rel, {"file": rel, "mirror": mirror})
            else:
                takes.setdefault(item, {"file": item, "mirror": mirror})
        elif isinstance(item, dict):
            take_where = f"{where}: files[{k}]"
            _check_keys(item, _TAKE_KEYS, take_where)
            file = _typed(item, "file", str, take_where, required=True)
            _typed(item, "mirror", bool, take_where, False)
            takes.pop(Path(file).as_posix(), None)
            takes.pop(file, None)
            explicit.append({"mirror": mirror, **item})
        else:
            raise _fail(where, f"files[{k}] must be a path, a glob pattern or a table, got {item!r}")
    return list(takes.values()) + explicit


def _frame_list(table: dict, key: str, where: str, length: int | None = None) -> list[int] | None:
    value = table.get(key)
    if value is None:
        return None
    if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise _fail(where, f"{key!r} must be a list of integer frame numbers, got {value!r}")
    if length is not None and len(value) != length:
        raise _fail(where, f"{key!r} must have {length} numbers, got {value!r}")
    return list(value)


@dataclass
class _Source:
    """One manifest entry's clip: loaded, range-cut, canonical names, resampled to the database rate."""

    clip: Clip  # database rate, canonical names
    file_fps: float
    start: int  # first file frame kept
    units: str = ""  # how the file's units were decided (`bvh.load_bvh_with_units`)

    def to_db_frame(self, file_frame: int, fps: float) -> int:
        return round((file_frame - self.start) * fps / self.file_fps)


def _load_source(entry: dict, where: str, base: Path, manifest: dict, fps: float, take: dict | None = None) -> _Source:
    """The clip of a locomotion entry, or of one take of an action entry (take: from `_takes`)."""
    from motionsplice.core.body_partition import PartitionError, canonical_joint_names
    from motionsplice.core.bvh import UNITS_M, load_bvh_with_units
    from motionsplice.core.clip import as_method_rig

    if take is not None:
        entry = {**{k: v for k, v in entry.items() if k not in _TAKE_KEYS and k != "files"}, **take}
    file = _typed(entry, "file", str, where, required=True)
    path = base / file
    if not path.is_file():
        raise _fail(where, f"file {str(path)!r} not found ({_relative_to(base)})")
    # the entry's own unit setting replaces the manifest's; with none, the units are guessed
    own = [k for k in _UNIT_KEYS if k in entry]
    units_from = entry if own else manifest
    scale = _typed(units_from, "scale", (int, float), where)
    height = _typed(units_from, "height_m", (int, float), where)
    units = _typed(units_from, "units", str, where)
    given = [k for k in _UNIT_KEYS if k in units_from]
    if len(given) > 1:
        raise _fail(where, f"give one of scale, height_m and units, not {' and '.join(given)}")
    for key, value in (("scale", scale), ("height_m", height)):
        if value is not None and not value > 0:
            raise _fail(where, f"{key} must be positive, got {value!r}")
    if units is not None and units not in UNITS_M:
        raise _fail(where, f"unknown units {units!r}; use one of {list(UNITS_M)}")
    try:
        clip, how = load_bvh_with_units(path, scale=scale, height_m=height, units=units, guess_units=True)
    except MotionspliceError as err:
        raise _fail(where, f"cannot read {file!r}: {err}") from None
    frames = _frame_list(entry, "frames", where, 2) or [0, clip.num_frames]
    start, stop = frames
    if not 0 <= start < stop <= clip.num_frames:
        raise _fail(where, f"frames {frames} out of range: {file!r} has frames 0..{clip.num_frames - 1}")
    if stop - start < 3:
        raise _fail(where, f"frames {frames} leave fewer than 3 frames")
    clip = clip.slice(start, stop)
    try:
        clip = as_method_rig(clip)
        clip = clip.with_(skeleton=canonical_joint_names(clip.skeleton))
    except (PartitionError, MotionDataError) as err:
        raise _fail(where, f"{file!r}: {err}") from None
    file_fps = clip.fps
    return _Source(clip.resample(fps), file_fps, start, how)


def _on_reference(clip: Clip, reference: Skeleton) -> Clip:
    """The clip's rotations on the reference rig; root translation scaled by the legs' ratio."""
    if clip.skeleton is reference or not clip.skeleton.same_topology(reference):
        return clip
    ratio = _leg_scale(reference) / _leg_scale(clip.skeleton)
    return Clip(reference, clip.root_pos * ratio, clip.local_rot, clip.fps)


def _leg_scale(skeleton: Skeleton) -> float:
    """Hip height of the rest pose (root to lowest joint): what the root translation scales with."""
    rest = skeleton.rest_positions()
    return float(-rest[:, 1].min()) or 1.0


def _build_locomotion(entry: dict, where: str, src: _Source, partition: BodyPartition, fps: float) -> Locomotion:
    from motionsplice.core.clip import close_cycle, find_cycle
    from motionsplice.core.footsteps import detect_cycle_contacts, detect_foot_contacts

    loop = _typed(entry, "loop", bool, where, False)
    cycle = _frame_list(entry, "cycle", where, 2)
    if cycle is not None and not loop:
        raise _fail(where, "'cycle' needs loop = true")
    clip = src.clip
    contacts = detect_foot_contacts(clip, partition)
    if loop:
        if cycle is not None:
            first, last = (src.to_db_frame(f, fps) for f in cycle)
            if not 0 <= first < last < clip.num_frames or last - first < 3:
                raise _fail(where, f"cycle {cycle} is not a range of at least 3 frames inside 'frames'")
        else:
            try:
                first, last = find_cycle(clip, contacts, partition)
            except MotionspliceError as err:
                raise _fail(where, f"loop = true but {err}") from None
        clip = close_cycle(clip.slice(first, last + 1), partition)
        contacts = detect_cycle_contacts(clip, partition)
    return Locomotion(entry["id"], clip, loop, contacts, ground_speed_mps(clip, loop), src.units)


def detect_apex_frames(
    clip: Clip,
    partition: BodyPartition,
    hand: str,
    kind: str = "reach",
    min_separation_s: float = 0.4,
) -> np.ndarray:
    """Frames of the hand's apexes: each prominent extremum of its reach, refined to its slowest frame.

    Reach: the greatest distance of the hand from its place at the take's first frame, in the
    character frame (a reach from a straight, hanging arm does not extend it). Punch, knock,
    other: greatest extension of the hand from the shoulder. Drink: the hand nearest the head
    (the arm is flexed at the apex). A peak counts when it stands out by a quarter of the arm
    length; within 0.1 s of it, the frame with the lowest hand speed is the apex (the hand
    stops at a target).
    """
    from scipy.signal import find_peaks

    from motionsplice.core.footsteps import joint_speeds

    pos = clip.global_positions()
    hand_j, shoulder_j = partition.hand(hand), partition.shoulder(hand)
    if shoulder_j < 0:
        raise MotionspliceError("partition has no shoulder joint: cannot detect apexes")
    arm_length = float(np.linalg.norm(pos[0, hand_j] - pos[0, shoulder_j]))
    sk = clip.skeleton
    arm_length = (
        float(sum(np.linalg.norm(sk.offsets[j]) for j in sk.chain(hand_j) if j not in sk.chain(shoulder_j)))
        or arm_length
    )
    distance = max(1, int(min_separation_s * clip.fps))
    if kind == "drink" and partition.head >= 0:
        signal = -np.linalg.norm(pos[:, hand_j] - pos[:, partition.head], axis=-1)
    elif kind == "reach":
        # A reach need not extend the arm (the hanging arm is already straight): its apex is
        # where the hand is farthest from where the take starts it, in the character frame.
        from motionsplice.core.clip import character_frame, to_character_frame

        origin, heading = character_frame(clip, partition, positions=pos)
        hand_body = to_character_frame(pos[:, hand_j], origin, heading)
        signal = np.linalg.norm(hand_body - hand_body[0], axis=-1)
    else:
        signal = np.linalg.norm(pos[:, hand_j] - pos[:, shoulder_j], axis=-1)
    peaks, _ = find_peaks(signal, prominence=0.25 * arm_length, distance=distance)
    speed = joint_speeds(pos[:, hand_j], clip.fps)
    half = max(1, round(0.1 * clip.fps))
    apexes = []
    for p in peaks:
        lo, hi = max(0, p - half), min(clip.num_frames, p + half + 1)
        # among frames still near the peak's value, the slowest
        near = signal[lo:hi] >= signal[p] - 0.05 * arm_length
        window = np.where(near, speed[lo:hi], np.inf)
        apexes.append(lo + int(np.argmin(window)))
    return np.array(apexes, dtype=np.int64)


def split_examples(
    clip: Clip, partition: BodyPartition, hand: str, apex_frames, window_s: float = 1.0
) -> list[tuple[Clip, int, int]]:
    """One (example clip, apex frame inside it, first frame in clip) per apex.

    Consecutive apexes are separated where the hand is slowest between them (its rest between
    two repetitions); each example spans at most window_s before and after its apex.
    """
    from motionsplice.core.footsteps import joint_speeds

    apexes = np.sort(np.asarray(apex_frames, dtype=np.int64))
    speed = joint_speeds(clip.global_positions()[:, partition.hand(hand)], clip.fps)
    width = max(1, round(0.1 * clip.fps))
    smooth = np.convolve(speed, np.ones(width) / width, mode="same")
    bounds = [0]
    for a, b in itertools.pairwise(apexes):
        lo, hi = a + (b - a) // 4, b - (b - a) // 4
        bounds.append(int(lo + np.argmin(smooth[lo : hi + 1])) if hi > lo else int((a + b) // 2))
    bounds.append(clip.num_frames - 1)
    window = round(window_s * clip.fps)
    out = []
    for i, apex in enumerate(apexes):
        first = max(bounds[i], apex - window)
        last = min(bounds[i + 1], apex + window)
        out.append((clip.slice(first, last + 1), int(apex - first), int(first)))
    return out


def _build_action_examples(
    entry: dict, where: str, take: dict, src: _Source, partition: BodyPartition, fps: float
) -> list[ActionExample]:
    hand, kind = entry["hand"], entry["kind"]
    window_s = _typed(entry, "window_s", (int, float), where, 1.0)
    if not window_s > 0:
        raise _fail(where, f"window_s must be positive, got {window_s!r}")
    apex_file = _frame_list(take, "apex", where)
    clip = src.clip
    if apex_file is not None:
        if not apex_file:
            raise _fail(where, "'apex' is empty")
        apexes = np.array([src.to_db_frame(f, fps) for f in apex_file])
        bad = [f for f, a in zip(apex_file, apexes, strict=True) if not 0 <= a < clip.num_frames]
        if bad:
            raise _fail(where, f"{take['file']!r}: apex frames {bad} outside 'frames'")
    else:
        apexes = detect_apex_frames(clip, partition, hand, kind)
        if len(apexes) == 0:
            raise _fail(where, f"{take['file']!r}: no {hand}-hand apex found; give 'apex' frames")
    examples = []
    for example, apex, first in split_examples(clip, partition, hand, apexes, window_s):
        file_frame = src.start + round(first * src.file_fps / fps)
        source = f"{take['file']}@{file_frame}"
        examples.append(ActionExample(example, apex, source))
    return examples


def _resolve_base(manifest_path: Path, data: dict, root) -> Path:
    if root is not None:
        return Path(root)
    text = data.get("root")
    if text is None:
        return manifest_path.parent
    if not isinstance(text, str):
        raise _fail(str(manifest_path), f"'root' must be a path string, got {text!r}")
    expanded = os.path.expandvars(text)
    if "$" in expanded:
        raise _fail(str(manifest_path), f"'root' {text!r} names an unset environment variable")
    base = Path(expanded)
    return base if base.is_absolute() else manifest_path.parent / base


def load_manifest(path: str | os.PathLike, root: str | os.PathLike | None = None) -> MotionDatabase:
    """A MotionDatabase from a TOML manifest (schema above); ManifestError names the bad entry.

    root overrides the manifest's own `root` (e.g. the CMU folder from an environment variable).
    Clips are renamed to canonical joint names and resampled to the database rate; loopable
    locomotion is trimmed to a closed cycle; actions are split into one example per apex.
    """
    from motionsplice.core.body_partition import PartitionError, partition_skeleton
    from motionsplice.core.clip import mirror

    manifest_path = Path(path)
    name = str(manifest_path)
    try:
        data = tomllib.loads(manifest_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ManifestError(f"manifest {name!r} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ManifestError(f"manifest {name!r} cannot be read: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ManifestError(f"{name}: not valid TOML: {err}") from None
    _check_keys(data, _TOP_KEYS, name)
    db_name = _typed(data, "name", str, name, required=True)
    fps = float(_typed(data, "fps", (int, float), name, 60.0))
    if not fps > 0:
        raise _fail(name, f"fps must be positive, got {fps!r}")
    retarget = _typed(data, "retarget", bool, name, True)
    overrides = _typed(data, "partition", dict, name, None)
    base = _resolve_base(manifest_path, data, root)
    loco_entries = _typed(data, "locomotion", list, name, [])
    action_entries = _typed(data, "actions", list, name, [])
    if not loco_entries:
        raise _fail(name, "needs at least one [[locomotion]] entry (its rig is the database skeleton)")

    def entry_where(kind: str, i: int, entry) -> str:
        if not isinstance(entry, dict):
            raise _fail(f"{name}: {kind}[{i}]", "must be a table")
        label = f" (id {entry['id']!r})" if isinstance(entry.get("id"), str) else ""
        return f"{name}: {kind}[{i}]{label}"

    # validate every entry's keys before loading anything (cheap errors first)
    loco_ids: set[str] = set()
    for i, entry in enumerate(loco_entries):
        where = entry_where("locomotion", i, entry)
        _check_keys(entry, _LOCO_KEYS, where)
        lid = _typed(entry, "id", str, where, required=True)
        _typed(entry, "file", str, where, required=True)
        if lid in loco_ids:
            raise _fail(where, f"duplicate locomotion id {lid!r}")
        loco_ids.add(lid)
    seen_actions: set[tuple[str, str]] = set()
    action_takes: dict[int, list[dict]] = {}
    for i, entry in enumerate(action_entries):
        where = entry_where("actions", i, entry)
        _check_keys(entry, _ACTION_KEYS, where)
        aid = _typed(entry, "id", str, where, required=True)
        hand = _typed(entry, "hand", str, where, required=True)
        kind = _typed(entry, "kind", str, where, "other")
        entry.setdefault("kind", kind)
        _typed(entry, "mirror", bool, where, False)
        action_takes[i] = _takes(entry, where, base)
        if hand not in HANDS:
            raise _fail(where, f"unknown hand {hand!r}; use one of {list(HANDS)}")
        if kind not in ACTION_KINDS:
            raise _fail(where, f"unknown kind {kind!r}; use one of {list(ACTION_KINDS)}")
        if (hand, aid) in seen_actions:
            raise _fail(where, f"duplicate {hand}-hand action {aid!r} (several takes: files = [...] in one entry)")
        tempo = entry.get("tempo_range")
        if tempo is not None and not (
            isinstance(tempo, list)
            and len(tempo) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in tempo)
            and 0 < tempo[0] <= 1 <= tempo[1]
        ):
            raise _fail(
                where, f"'tempo_range' must be [slowest, fastest] time scales with 0 < a <= 1 <= b, got {tempo!r}"
            )
        effector = _typed(entry, "effector", str, where, None)
        if effector is not None and effector not in EFFECTOR_KINDS:
            raise _fail(where, f"unknown effector {effector!r}; use one of {list(EFFECTOR_KINDS)}")
        seen_actions.add((hand, aid))
    reference_id = _typed(data, "reference", str, name, loco_entries[0]["id"])
    if reference_id not in loco_ids:
        raise _fail(name, f"reference {reference_id!r} is not a locomotion id")

    sources = {}  # (kind, entry index, take index) -> source
    for i, entry in enumerate(loco_entries):
        sources[("locomotion", i, 0)] = _load_source(entry, entry_where("locomotion", i, entry), base, data, fps)
    for i, entry in enumerate(action_entries):
        for k, take in enumerate(action_takes[i]):
            where = entry_where("actions", i, entry)
            sources[("actions", i, k)] = _load_source(entry, where, base, data, fps, take)
    ref_index = next(i for i, e in enumerate(loco_entries) if e["id"] == reference_id)
    skeleton = sources[("locomotion", ref_index, 0)].clip.skeleton
    try:
        partition = partition_skeleton(skeleton, overrides)
    except PartitionError as err:
        raise _fail(name, f"partition: {err}") from None
    if retarget:
        for src in sources.values():
            src.clip = _on_reference(src.clip, skeleton)

    def partition_for(clip: Clip, where: str) -> BodyPartition:
        if clip.skeleton.same_topology(skeleton):
            return partition
        try:
            return partition_skeleton(clip.skeleton, overrides)
        except PartitionError as err:
            raise _fail(where, f"partition: {err}") from None

    locomotion = {}
    for i, entry in enumerate(loco_entries):
        where = entry_where("locomotion", i, entry)
        src = sources[("locomotion", i, 0)]
        locomotion[entry["id"]] = _build_locomotion(entry, where, src, partition_for(src.clip, where), fps)
    actions: dict[str, dict[str, Action]] = {hand: {} for hand in HANDS}
    for i, entry in enumerate(action_entries):
        where = entry_where("actions", i, entry)
        hand, aid = entry["hand"], entry["id"]
        other = "left" if hand == "right" else "right"
        options = {
            "tempo_range": tuple(float(v) for v in entry["tempo_range"]) if "tempo_range" in entry else None,
            "effector": entry.get("effector"),
        }
        for k, take in enumerate(action_takes[i]):
            src = sources[("actions", i, k)]
            examples = _build_action_examples(entry, where, take, src, partition_for(src.clip, where), fps)
            actions[hand].setdefault(aid, Action(aid, hand, entry["kind"], [], **options)).examples.extend(examples)
            if not take.get("mirror", False):
                continue
            mirrored = [ActionExample(mirror(ex.clip), ex.apex_frame, f"{ex.source} (mirrored)") for ex in examples]
            if retarget:  # the mirror of an asymmetric rig is another rig: back onto the reference
                mirrored = [
                    ActionExample(_on_reference(ex.clip, skeleton), ex.apex_frame, ex.source) for ex in mirrored
                ]
            target = actions[other].setdefault(aid, Action(aid, other, entry["kind"], [], **options))
            if target.kind != entry["kind"]:
                raise _fail(where, f"mirrored {other}-hand action {aid!r} has kind {target.kind!r}")
            target.examples.extend(mirrored)
    from motionsplice.core.stature import rig_height

    height_m, _ = rig_height(locomotion[reference_id].clip, partition)
    return MotionDatabase(db_name, skeleton, partition, fps, locomotion, actions, [], height_m=height_m)
