"""BVH read/write and forward kinematics, on the real CMU clips and on hand-written files."""

from __future__ import annotations

import io
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.bvh import CMU_UNIT_M, _parse_motion_fast, channel_table, load_bvh, save_bvh, snap_fps
from motionsplice.errors import BVHError, MotionspliceError
from scipy.spatial.transform import Rotation

# frames per clip, from shared/mocap/cmu/README.md
CMU_FRAMES = {"16_21": 313, "16_11": 534, "16_35": 163, "131_01": 994, "143_23": 815, "79_38": 542}


def raw_motion(path: Path) -> np.ndarray:
    """The motion table of a BVH file, read independently of motionsplice.core.bvh."""
    data = path.read_bytes()
    start = data.index(b"\n", data.index(b"Frame Time")) + 1
    return np.loadtxt(io.BytesIO(data[start:]), ndmin=2)


def angle_diff_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Difference of angles, wrapped to [-180, 180)."""
    return (a - b + 180.0) % 360.0 - 180.0


def rotation_columns(channels) -> np.ndarray:
    flags = [c.endswith("rotation") for chans in channels for c in chans]
    return np.array(flags, dtype=bool)


# -- the real CMU clips ------------------------------------------------------------------
def test_every_cmu_clip_loads(cmu_clips):
    for name, clip in cmu_clips.items():
        assert clip.num_frames == CMU_FRAMES[name], name
        assert clip.skeleton.num_joints == 31, name
        assert len(clip.skeleton.end_sites) == 7, name
        assert clip.fps == 120.0, name  # frame time .0083333 snapped
        assert np.isfinite(clip.root_pos).all() and np.isfinite(clip.local_rot).all()
        np.testing.assert_allclose(np.linalg.norm(clip.local_rot, axis=-1), 1.0, atol=1e-12)
        # in metres: a person of plausible size, hips around a metre up at the start
        assert 1.2 < clip.skeleton.height() < 2.0, (name, clip.skeleton.height())
        assert 0.5 < clip.root_pos[-1, 1] < 1.3, (name, clip.root_pos[-1])


def test_channels_match_the_file(cmu_dir, cmu_clips):
    """The clip's channels, re-derived from its quaternions, equal the file's numbers."""
    for name, clip in cmu_clips.items():
        raw = raw_motion(cmu_dir / f"{name}.bvh")
        table = channel_table(clip, scale=CMU_UNIT_M)
        assert table.shape == raw.shape
        rot = rotation_columns(clip.skeleton.channels)
        np.testing.assert_allclose(table[:, ~rot], raw[:, ~rot], atol=1e-9, err_msg=name)
        assert np.abs(angle_diff_deg(table[:, rot], raw[:, rot])).max() < 1e-6, name


@pytest.mark.parametrize("scale", [CMU_UNIT_M, 1.0])
def test_cmu_round_trip(cmu_clips, tmp_path, scale):
    """read -> write -> read: channels to 1e-6, joint positions to 1e-9 m (file units or metres)."""
    for name, clip in cmu_clips.items():
        path = tmp_path / f"{name}.bvh"
        save_bvh(clip, path, scale=scale)
        again = load_bvh(path, scale=scale)
        assert again.skeleton.names == clip.skeleton.names
        assert again.skeleton.channels == clip.skeleton.channels
        np.testing.assert_array_equal(again.skeleton.parents, clip.skeleton.parents)
        assert again.fps == clip.fps
        a, b = channel_table(clip), channel_table(again)
        rot = rotation_columns(clip.skeleton.channels)
        assert np.abs(angle_diff_deg(a[:, rot], b[:, rot])).max() < 1e-6, name
        assert np.abs(a[:, ~rot] - b[:, ~rot]).max() < 1e-9, name
        assert np.abs(clip.global_positions() - again.global_positions()).max() < 1e-9, name
        ends_a, ends_b = clip.end_site_positions(), again.end_site_positions()
        for j in ends_a:
            assert np.abs(ends_a[j] - ends_b[j]).max() < 1e-9, name


def test_fk_agrees_with_pybvh(cmu_dir, cmu_clips):
    pybvh = pytest.importorskip("pybvh")
    for name, clip in cmu_clips.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = pybvh.read_bvh_file(cmu_dir / f"{name}.bvh", world_up="+y")
        assert ref.joint_names == list(clip.skeleton.names)
        # pybvh works in file units; compare in metres
        ref_pos = ref.joint_positions() * CMU_UNIT_M
        assert np.abs(clip.global_positions() - ref_pos).max() < 1e-9, name
        # end sites too: pybvh's node list interleaves them; find each by its parent joint
        tips = ref.joint_tips
        nodes = ref.node_positions() * CMU_UNIT_M
        for j, pos in clip.end_site_positions().items():
            tip = tips[clip.skeleton.names[j]]
            assert tip is not None
            assert np.abs(pos - nodes[:, tip]).max() < 1e-9, name


def test_written_files_read_the_same_in_pybvh(cmu_clips, tmp_path):
    """Our writer's output is standard BVH: another parser poses it identically."""
    pybvh = pytest.importorskip("pybvh")
    for name in ("16_21", "131_01"):
        clip = cmu_clips[name]
        path = tmp_path / f"{name}.bvh"
        save_bvh(clip, path, scale=0.01)  # centimetres, as most tools expect
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = pybvh.read_bvh_file(path, world_up="+y")
        assert ref.joint_names == list(clip.skeleton.names)
        assert ref.fps == pytest.approx(clip.fps)
        assert np.abs(ref.joint_positions() * 0.01 - clip.global_positions()).max() < 1e-9, name


def test_global_rotations_are_consistent_with_positions(cmu_clips):
    """World rotation of a parent carries each child's offset to the child's world position."""
    clip = cmu_clips["143_23"]
    pos, rot = clip.global_transforms()
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-12)
    sk = clip.skeleton
    for j in range(1, sk.num_joints):
        p = sk.parents[j]
        expected = pos[:, p] + quat.rotate(rot[:, p], sk.offsets[j])
        assert np.abs(pos[:, j] - expected).max() < 1e-12
        np.testing.assert_allclose(
            quat.canonical(rot[:, j]), quat.canonical(quat.mul(rot[:, p], clip.local_rot[:, j])), atol=1e-12
        )


def test_resample_120_to_60_keeps_positions(cmu_clips):
    for name, clip in cmu_clips.items():
        half = clip.resample(60.0)
        assert half.fps == 60.0
        assert half.num_frames == (clip.num_frames - 1) // 2 + 1
        original = clip.global_positions()[::2]
        resampled = half.global_positions()
        assert np.abs(resampled - original).max() < 1e-3, name  # 1 mm at shared frames


def test_resample_between_frames_interpolates(cmu_clips):
    """At 50 fps most samples fall between 120 fps frames; joints stay near their neighbours."""
    clip = cmu_clips["16_21"]
    resampled = clip.resample(50.0)
    pos = clip.global_positions()
    t = np.arange(resampled.num_frames) / 50.0 * clip.fps
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, clip.num_frames - 1)
    a = (t - lo)[:, None, None]
    linear = pos[lo] * (1 - a) + pos[hi] * a
    # slerped joint rotations vs linearly interpolated positions: close, not equal
    assert np.abs(resampled.global_positions() - linear).max() < 5e-3


def test_sample_and_resample_reject_bad_input(cmu_clips):
    clip = cmu_clips["16_35"]
    for fps in (0.0, -60.0, float("nan"), float("inf")):
        with pytest.raises(MotionspliceError, match="fps"):
            clip.resample(fps)
    with pytest.raises(MotionspliceError, match="finite"):
        clip.sample(np.array([0.0, float("nan")]))
    with pytest.raises(MotionspliceError, match="no frames"):
        clip.slice(0, 0).sample(np.array([0.0]))
    one = clip.sample(0.5)  # a scalar time gives a one-frame clip
    assert one.num_frames == 1
    np.testing.assert_allclose(one.global_positions()[0], clip.global_positions()[60], atol=1e-12)


def test_height_m_scales_the_rig(cmu_dir):
    clip = load_bvh(cmu_dir / "16_35.bvh", height_m=1.75)
    assert clip.skeleton.height() == pytest.approx(1.75)
    reference = load_bvh(cmu_dir / "16_35.bvh", scale=CMU_UNIT_M)
    factor = 1.75 / reference.skeleton.height()
    np.testing.assert_allclose(clip.global_positions(), reference.global_positions() * factor, atol=1e-12)


@pytest.mark.parametrize("kwargs", [{"scale": 0.0}, {"scale": -1.0}, {"height_m": float("nan")}])
def test_bad_scale_is_rejected(cmu_dir, kwargs):
    with pytest.raises(BVHError, match="positive"):
        load_bvh(cmu_dir / "16_35.bvh", **kwargs)


def test_euler_conversion_matches_scipy_in_every_order():
    rng = np.random.default_rng(3)
    angles = rng.uniform(-400.0, 400.0, size=(50, 4, 3))
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        expected = Rotation.from_euler(order, angles.reshape(-1, 3), degrees=True).as_quat().reshape(50, 4, 4)
        got = quat.from_euler(order, angles)
        np.testing.assert_allclose(quat.canonical(got), quat.canonical(expected), atol=1e-12, err_msg=order)


def test_fps_snap():
    assert snap_fps(0.0083333) == 120.0
    assert snap_fps(0.008333) == 120.0
    assert snap_fps(1 / 30.0) == 30.0
    assert snap_fps(0.0333333) == 30.0
    assert snap_fps(1 / 23.976) == pytest.approx(23.976)  # not within 0.01% of 24: kept
    assert snap_fps(0.01) == 100.0


# -- hand-written files: any hierarchy, channel order, layout ----------------------------------
# Root rotation-first in XYZ order; a 6-channel non-root joint with Xposition first and
# interleaved rotations; several rotation orders; end sites.
HIERARCHY_TEMPLATE = [
    "HIERARCHY",
    "ROOT Pelvis",
    "{",
    "\tOFFSET 1.5 90.0 -2.0",
    "\tCHANNELS 6 Xrotation Yrotation Zrotation Xposition Yposition Zposition",
    "\tJOINT Chest",
    "\t{",
    "\t\tOFFSET 0.0 20.0 1.0",
    "\t\tCHANNELS 3 Yrotation Xrotation Zrotation",
    "\t\tJOINT Arm",
    "\t\t{",
    "\t\t\tOFFSET 15.0 5.0 0.0",
    "\t\t\tCHANNELS 6 Xposition Zrotation Yposition Xrotation Zposition Yrotation",
    "\t\t\tEnd Site",
    "\t\t\t{",
    "\t\t\t\tOFFSET 25.0 0.0 0.0",
    "\t\t\t}",
    "\t\t}",
    "\t\tJOINT Head",
    "\t\t{",
    "\t\t\tOFFSET 0.0 12.0 0.0",
    "\t\t\tCHANNELS 3 Zrotation Yrotation Xrotation",
    "\t\t\tEnd Site",
    "\t\t\t{",
    "\t\t\t\tOFFSET 0.0 10.0 0.0",
    "\t\t\t}",
    "\t\t}",
    "\t}",
    "\tJOINT Leg",
    "\t{",
    "\t\tOFFSET -10.0 -5.0 0.0",
    "\t\tCHANNELS 3 Xrotation Zrotation Yrotation",
    "\t\tEnd Site",
    "\t\t{",
    "\t\t\tOFFSET 0.0 -40.0 0.0",
    "\t\t}",
    "\t}",
    "}",
]
JOINTS = ["Pelvis", "Chest", "Arm", "Head", "Leg"]
PARENTS = [-1, 0, 1, 1, 0]
CHANNELS = [
    ["Xrotation", "Yrotation", "Zrotation", "Xposition", "Yposition", "Zposition"],
    ["Yrotation", "Xrotation", "Zrotation"],
    ["Xposition", "Zrotation", "Yposition", "Xrotation", "Zposition", "Yrotation"],
    ["Zrotation", "Yrotation", "Xrotation"],
    ["Xrotation", "Zrotation", "Yrotation"],
]
OFFSETS = np.array([[1.5, 90.0, -2.0], [0.0, 20.0, 1.0], [15.0, 5.0, 0.0], [0.0, 12.0, 0.0], [-10.0, -5.0, 0.0]])
END_SITES = {2: [25.0, 0.0, 0.0], 3: [0.0, 10.0, 0.0], 4: [0.0, -40.0, 0.0]}
FRAMES = 5
WIDTH = sum(len(c) for c in CHANNELS)


def sample_motion(seed: int = 7) -> np.ndarray:
    """Random channel values; middle Euler angles within +-80 deg so triplets are unique."""
    rng = np.random.default_rng(seed)
    cols = []
    for chans in CHANNELS:
        rot_seen = 0
        for c in chans:
            if c.endswith("position"):
                cols.append(rng.uniform(-30, 30, FRAMES))
            else:
                limit = 80.0 if rot_seen == 1 else 170.0
                cols.append(rng.uniform(-limit, limit, FRAMES))
                rot_seen += 1
    return np.stack(cols, axis=1)


def bvh_text(values: np.ndarray, newline: str = "\n", frame_time: str = "0.0333333") -> str:
    lines = [*HIERARCHY_TEMPLATE, "MOTION", f"Frames: {len(values)}", f"Frame Time: {frame_time}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    if newline == "mixed":
        return "".join(ln + ("\r\n" if i % 2 else "\n") for i, ln in enumerate(lines))
    return newline.join(lines) + newline


def reference_fk(values: np.ndarray) -> np.ndarray:
    """World joint positions by rotation matrices, independent of motionsplice (file units)."""
    frames = len(values)
    world_r = np.zeros((frames, len(JOINTS), 3, 3))
    world_p = np.zeros((frames, len(JOINTS), 3))
    col = 0
    for j, chans in enumerate(CHANNELS):
        block = values[:, col : col + len(chans)]
        col += len(chans)
        rot = [(c[0], block[:, i]) for i, c in enumerate(chans) if c.endswith("rotation")]
        local_r = Rotation.from_euler("".join(a for a, _ in rot), np.stack([v for _, v in rot], 1), degrees=True)
        pos = {c[0]: block[:, i] for i, c in enumerate(chans) if c.endswith("position")}
        translation = np.stack([pos["X"], pos["Y"], pos["Z"]], 1) if pos else np.tile(OFFSETS[j], (frames, 1))
        if PARENTS[j] < 0:
            world_r[:, j] = local_r.as_matrix()
            world_p[:, j] = translation
        else:
            p = PARENTS[j]
            world_r[:, j] = world_r[:, p] @ local_r.as_matrix()
            world_p[:, j] = world_p[:, p] + np.einsum("fij,fj->fi", world_r[:, p], translation)
    return world_p


@pytest.mark.parametrize("newline", ["\n", "\r\n", "mixed"])
def test_hand_written_file_loads_and_round_trips(tmp_path, newline):
    values = sample_motion()
    path = tmp_path / "hand.bvh"
    path.write_bytes(bvh_text(values, newline).encode())
    clip = load_bvh(path, scale=0.01)
    assert clip.skeleton.names == tuple(JOINTS)
    assert [list(c) for c in clip.skeleton.channels] == CHANNELS
    np.testing.assert_array_equal(clip.skeleton.parents, PARENTS)
    np.testing.assert_allclose(clip.skeleton.offsets, OFFSETS * 0.01)
    assert sorted(clip.skeleton.end_sites) == sorted(END_SITES)
    assert clip.fps == 30.0
    assert clip.local_translation is not None  # the Arm's position channels
    # FK against an independent rotation-matrix implementation, in metres
    expected = reference_fk(np.round(values, 6)) * 0.01
    assert np.abs(clip.global_positions() - expected).max() < 1e-9
    # the table written back equals the file's numbers, in each joint's own order
    table = channel_table(clip, scale=0.01)
    rot = rotation_columns(CHANNELS)
    assert np.abs(angle_diff_deg(table[:, rot], np.round(values, 6)[:, rot])).max() < 1e-6
    assert np.abs(table[:, ~rot] - np.round(values, 6)[:, ~rot]).max() < 1e-9
    # write -> read
    out = tmp_path / "again.bvh"
    save_bvh(clip, out, scale=0.01)
    text = out.read_text()
    for chans in CHANNELS:
        assert f"CHANNELS {len(chans)} {' '.join(chans)}" in text
    again = load_bvh(out, scale=0.01)
    assert again.fps == 30.0
    assert np.abs(again.global_positions() - clip.global_positions()).max() < 1e-9
    table_again = channel_table(again, scale=0.01)
    assert np.abs(angle_diff_deg(table_again[:, rot], table[:, rot])).max() < 1e-6
    assert np.abs(table_again[:, ~rot] - table[:, ~rot]).max() < 1e-9


def test_joint_with_only_position_channels(tmp_path):
    """A translation-only joint keeps the identity rotation; positions checked by hand."""
    text = "\n".join(
        [
            "HIERARCHY",
            "ROOT Root",
            "{",
            "  OFFSET 0 0 0",
            "  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation",
            "  JOINT Slider",
            "  {",
            "    OFFSET 0 1 0",
            "    CHANNELS 3 Xposition Yposition Zposition",
            "    JOINT Tip",
            "    {",
            "      OFFSET 0 0 2",
            "      CHANNELS 3 Zrotation Xrotation Yrotation",
            "      End Site",
            "      {",
            "        OFFSET 0 0 1",
            "      }",
            "    }",
            "  }",
            "}",
            "MOTION",
            "Frames: 2",
            "Frame Time: 0.5",
            "0 0 0  0 0 0   0 1 0   0 0 0",
            "1 0 0  90 0 0  3 1 0   0 0 0",
        ]
    )
    path = tmp_path / "slider.bvh"
    path.write_text(text)
    clip = load_bvh(path)
    assert clip.fps == 2.0
    np.testing.assert_allclose(quat.canonical(clip.local_rot[:, 1]), [[0, 0, 0, 1]] * 2, atol=1e-15)
    pos = clip.global_positions()
    # frame 0: nothing rotates; the slider sits at its channels (0, 1, 0), the tip 2 ahead
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 1, 0], [0, 1, 2]], atol=1e-12)
    # frame 1: root at x=1 turned 90 deg about +Y, so local +X -> world -Z, +Z -> world +X
    np.testing.assert_allclose(pos[1], [[1, 0, 0], [1, 1, -3], [3, 1, -3]], atol=1e-12)
    end = clip.end_site_positions()[2]
    np.testing.assert_allclose(end, [[0, 1, 3], [4, 1, -3]], atol=1e-12)


def test_tab_and_space_layouts_are_equivalent(tmp_path):
    values = sample_motion(11)
    tabs = bvh_text(values)
    spaces = tabs.replace("\t", "    ").replace(" ", "  ")
    (tmp_path / "a.bvh").write_text(tabs)
    (tmp_path / "b.bvh").write_text(spaces)
    a, b = load_bvh(tmp_path / "a.bvh"), load_bvh(tmp_path / "b.bvh")
    np.testing.assert_array_equal(a.global_positions(), b.global_positions())


def test_bom_blank_lines_and_lowercase_channel_names(tmp_path):
    values = sample_motion(5)
    text = bvh_text(values)
    plain = tmp_path / "plain.bvh"
    plain.write_text(text)
    lines = text.split("\n")
    body_start = lines.index(next(ln for ln in lines if ln.startswith("Frame Time"))) + 1
    lines[body_start:body_start] = ["", "   "]  # blank lines before and inside the body
    lines.insert(body_start + 4, "")
    odd = "\n".join(lines).replace("Zrotation Yrotation Xrotation", "zrotation YROTATION Xrotation")
    messy = tmp_path / "messy.bvh"
    messy.write_bytes(b"\xef\xbb\xbf" + odd.encode())
    a, b = load_bvh(plain), load_bvh(messy)
    assert b.skeleton.channels == a.skeleton.channels  # canonical spelling kept
    np.testing.assert_array_equal(a.global_positions(), b.global_positions())


def test_single_frame_file(tmp_path):
    values = sample_motion()[:1]
    (tmp_path / "one.bvh").write_text(bvh_text(values))
    clip = load_bvh(tmp_path / "one.bvh")
    assert clip.num_frames == 1
    assert np.abs(clip.global_positions() - reference_fk(np.round(values, 6))).max() < 1e-9


# -- malformed files -------------------------------------------------------------------
def _line_of(lines: list[str], prefix: str) -> int:
    """1-based number of the first line starting (after indentation) with prefix."""
    return next(i + 1 for i, ln in enumerate(lines) if ln.strip().startswith(prefix))


def _valid_lines() -> list[str]:
    return bvh_text(sample_motion()).split("\n")[:-1]


def _motion_row_line(lines: list[str], row: int) -> int:
    return _line_of(lines, "Frame Time") + 1 + row


def _mutations():
    """(id, mutate(lines) -> text, expected line number or None, message fragment)."""
    base = _valid_lines()

    def replace_line(number: int, new: str):
        return lambda ls: "\n".join([*ls[: number - 1], new, *ls[number:]]) + "\n"

    def drop_line(number: int):
        return lambda ls: "\n".join(ls[: number - 1] + ls[number:]) + "\n"

    row1 = _motion_row_line(base, 1)
    row2 = _motion_row_line(base, 2)
    last_row = _motion_row_line(base, FRAMES - 1)
    frames_line = _line_of(base, "Frames:")
    head_channels = _line_of(base, "CHANNELS 3 Yrotation")
    chest_offset = _line_of(base, "OFFSET 0.0 20.0")
    motion_line = _line_of(base, "MOTION")
    short_row = " ".join(base[row1 - 1].split()[:-1])
    long_row = base[row1 - 1] + " 1.0"
    bad_number = " ".join(["abc", *base[row2 - 1].split()[1:]])
    return [
        ("truncated motion", lambda ls: "\n".join(ls[: row2 - 1]) + "\n", row1, f"file ends after 2 of {FRAMES}"),
        ("truncated mid-row", lambda ls: "\n".join([*ls[: row2 - 1], ls[row2 - 1][:20]]), row2, "channel values"),
        ("truncated hierarchy", lambda ls: "\n".join(ls[:20]) + "\n", 20, "unexpected end"),
        (
            "row with a value missing",
            replace_line(row1, short_row),
            row1,
            f"expected {WIDTH} channel values, got {WIDTH - 1}",
        ),
        (
            "row with a value too many",
            replace_line(row1, long_row),
            row1,
            f"expected {WIDTH} channel values, got {WIDTH + 1}",
        ),
        ("non-number in motion", replace_line(row2, bad_number), row2, "'abc'"),
        ("nan in motion", replace_line(row2, bad_number.replace("abc", "nan")), row2, "finite"),
        ("non-number in offset", replace_line(chest_offset, "\t\tOFFSET 0.0 twenty 1.0"), chest_offset, "numbers"),
        ("channel count", replace_line(head_channels, "\t\tCHANNELS 3 Yrotation Xrotation"), head_channels, "says 3"),
        (
            "unknown channel",
            replace_line(head_channels, "\t\tCHANNELS 3 Yrotation Xrotation Wrotation"),
            head_channels,
            "unknown channel",
        ),
        ("missing MOTION", lambda ls: "\n".join(ls[: motion_line - 1]) + "\n", motion_line - 1, "MOTION"),
        ("MOTION line removed", drop_line(motion_line), motion_line, "MOTION"),
        (
            "missing closing brace",
            drop_line(motion_line - 1),
            motion_line - 1,
            "expected JOINT, End Site or '}', got MOTION",
        ),
        (
            "extra closing brace",
            lambda ls: "\n".join([*ls[: motion_line - 1], "}", *ls[motion_line - 1 :]]) + "\n",
            motion_line,
            "expected MOTION",
        ),
        ("missing opening brace", drop_line(3), 3, "'{'"),
        ("frame count not a number", replace_line(frames_line, "Frames: many"), frames_line, "frame count"),
        ("zero frames", replace_line(frames_line, "Frames: 0"), frames_line, "at least one frame"),
        ("fewer frames than rows", replace_line(frames_line, "Frames: 2"), _motion_row_line(base, 2), "found more"),
        ("more frames than rows", replace_line(frames_line, "Frames: 9"), last_row, f"file ends after {FRAMES} of 9"),
        ("missing frame time", drop_line(frames_line + 1), frames_line + 1, "Frame Time"),
        ("negative frame time", replace_line(frames_line + 1, "Frame Time: -0.01"), frames_line + 1, "positive"),
        ("empty file", lambda ls: "", 1, "empty"),
        ("whitespace only", lambda ls: "\n \n\t\n", 1, "empty"),
        ("not a BVH", lambda ls: "hello world\n" * 10, 1, "HIERARCHY"),
    ]


@pytest.mark.parametrize("case", _mutations(), ids=lambda c: c[0])
def test_malformed_file_raises_bvh_error_with_line(tmp_path, case):
    _, mutate, line, fragment = case
    path = tmp_path / "bad.bvh"
    path.write_text(mutate(_valid_lines()))
    with pytest.raises(BVHError) as info:
        load_bvh(path)
    assert info.value.line == line, str(info.value)
    assert fragment in str(info.value)
    assert f"line {line}" in str(info.value)
    assert str(path) in str(info.value)


def test_binary_garbage_raises_bvh_error(tmp_path):
    path = tmp_path / "garbage.bvh"
    path.write_bytes(np.random.default_rng(0).bytes(50_000))
    with pytest.raises(BVHError, match="HIERARCHY"):
        load_bvh(path)


def test_garbage_after_a_valid_header_raises_bvh_error(tmp_path):
    text = bvh_text(sample_motion())
    header = text[: text.index("Frame Time")]
    path = tmp_path / "garbage_body.bvh"
    path.write_bytes(header.encode() + b"Frame Time: 0.01\n" + np.random.default_rng(1).bytes(2000))
    with pytest.raises(BVHError) as info:
        load_bvh(path)
    assert info.value.line is not None


def test_number_python_reads_but_numpy_does_not(tmp_path):
    lines = _valid_lines()
    row = _motion_row_line(lines, 1)
    lines[row - 1] = " ".join(["1_0", *lines[row - 1].split()[1:]])
    path = tmp_path / "underscore.bvh"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(BVHError, match="unreadable motion data") as info:
        load_bvh(path)
    assert info.value.line is not None


def test_missing_file_raises_bvh_error(tmp_path):
    with pytest.raises(BVHError, match="cannot read"):
        load_bvh(tmp_path / "nope.bvh")


def _write_garbage(path: Path, prefix: bytes, size: int) -> None:
    block = np.random.default_rng(2).bytes(1 << 20)
    with open(path, "wb") as f:
        f.write(prefix)
        for _ in range(size // len(block)):
            f.write(block)


@pytest.mark.parametrize("with_header", [False, True], ids=["garbage", "valid header then garbage"])
def test_100mb_of_garbage_is_rejected_quickly_with_bounded_memory(tmp_path, with_header):
    size = 100 << 20
    prefix = b""
    if with_header:
        text = bvh_text(sample_motion())
        prefix = text[: text.index("Frame Time")].encode() + b"Frame Time: 0.01\n"
    path = tmp_path / "big.bvh"
    _write_garbage(path, prefix, size)
    assert path.stat().st_size >= size
    tracemalloc.start()
    try:
        start = time.perf_counter()
        with pytest.raises(BVHError):
            load_bvh(path)
        elapsed = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20, f"peak {peak / 2**20:.1f} MiB"  # the header limit is 1 MiB
    assert elapsed < 2.0, f"{elapsed:.2f} s"


# -- the fast motion parser ----------------------------------------------------------------
def _loadtxt(body: bytes) -> np.ndarray:
    return np.loadtxt(io.BytesIO(body), comments=None, ndmin=2)


def test_fast_motion_parser_is_bit_identical_to_loadtxt_on_the_cmu_clips(cmu_dir, cmu_clips):
    for name in cmu_clips:
        data = (cmu_dir / f"{name}.bvh").read_bytes()
        body = data[data.index(b"\n", data.index(b"Frame Time")) + 1 :]
        want = _loadtxt(body)
        got = _parse_motion_fast(body, *want.shape)
        assert got is not None, name
        assert got.tobytes() == want.tobytes(), name  # bit for bit, signs of zero included


@pytest.mark.parametrize("fmt", ["%.0f", "%.1f", "%.4f", "%.6f", "%+.3f", "%.10f", "%.12f", "%g", "%.17g"])
def test_fast_motion_parser_is_bit_identical_to_loadtxt_or_declines(fmt):
    rng = np.random.default_rng(3)
    for spread in (1e-3, 1.0, 1e2, 1e5):
        x = rng.normal(0.0, spread, (40, 7))
        x[0, :3] = [0.0, -0.0, 5e-7]
        lines = [" ".join(fmt % v for v in row) for row in x]
        body = ("\r\n".join(lines[:20]) + "\n\n  \n" + "\n".join(lines[20:]) + "\n").encode()
        got = _parse_motion_fast(body, 40, 7)
        if got is not None:  # it may decline (an exponent, too many digits): loadtxt reads those
            assert got.tobytes() == _loadtxt(body).tobytes()
    # what every writer of plain decimals gives is read by the fast path
    plain = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in x).encode()
    assert _parse_motion_fast(plain, 40, 7) is not None


@pytest.mark.parametrize(
    "body",
    [
        b"1 2\n3 4 5\n",  # a short and a long line with the right total
        b"1 2 3\n4\n",
        b"1 2\r3 4\n",  # a lone carriage return (loadtxt refuses it)
        b"1..2 3\n4 5\n",
        b"1-2 3\n4 5\n",  # a sign inside a token
        b"- 3\n4 5\n",  # no digit
        b". 3\n4 5\n",
        b"1e3 3\n4 5\n",  # exponents, nan, underscores, form feeds: loadtxt's business
        b"nan 3\n4 5\n",
        b"1_0 3\n4 5\n",
        b"1\x0c3\n4 5\n",
        b"1234567890123456 3\n4 5\n",  # more digits than an exact double holds
        b"1 2\n3 4\n5 6\n",  # more frames than declared
        b"",
    ],
)
def test_fast_motion_parser_declines_what_it_does_not_read_exactly(body):
    assert _parse_motion_fast(body, 2, 2) is None


def test_fast_motion_parser_reads_signs_points_and_blank_lines():
    got = _parse_motion_fast(b"\n-0.0 .5\r\n\n 5. +3\t\r\n-.25 007\n", 3, 2)
    assert got.tobytes() == np.array([[-0.0, 0.5], [5.0, 3.0], [-0.25, 7.0]]).tobytes()


def test_fast_motion_parser_reads_chunk_by_chunk(monkeypatch):
    import motionsplice.core.bvh as bvh_module

    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 50.0, (30, 5))
    lines = [" ".join(f"{v:.4f}" for v in row) for row in x]
    lines[3:3] = ["", "   "]  # blank lines
    body = ("\n".join(lines) + "\n\n").encode()
    want = _loadtxt(body)
    for chunk in (1, 7, 64, 200, 1 << 16):  # never above the size the scratch buffers were made for
        monkeypatch.setattr(bvh_module, "_FAST_CHUNK", chunk)
        got = _parse_motion_fast(body, 30, 5)
        assert got is not None and got.tobytes() == want.tobytes(), chunk
        assert _parse_motion_fast(body, 29, 5) is None  # more frames than declared
        assert _parse_motion_fast(body, 31, 5) is None  # fewer
