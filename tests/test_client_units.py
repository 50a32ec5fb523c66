"""Client SDK pieces that need no server: binary decoding, conversions, BVH writer, PosePlayer."""

from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
import pytest
from motionsplice.core.bvh import load_bvh
from motionsplice_client import (
    Character,
    Frame,
    HandTask,
    InvalidInputError,
    Joint,
    Skeleton,
    SpliceRequest,
    StartPose,
    StreamProtocolError,
    decode_binary_frame,
    encode_binary_frame,
    frame_from_json,
)
from motionsplice_client import _quat as cq
from motionsplice_client import frames as frames_mod
from motionsplice_client.bvh_writer import write_bvh
from motionsplice_client.conventions import (
    frame_to_unity,
    frame_to_unreal,
    positions_to_unity,
    positions_to_unreal,
    quats_to_unity,
    quats_to_unreal,
    skeleton_to_unity,
    skeleton_to_unreal,
)
from motionsplice_client.errors import (
    AuthError,
    InvalidRequestError,
    NotFoundError,
    RateLimitedError,
    StreamBusyError,
    StreamRejectedError,
    UnavailableError,
    UnreachableTargetError,
    api_error_from_response,
    stream_error_from_close,
)
from motionsplice_client.player import PosePlayer
from motionsplice_client.stream import StreamOptions, _StreamCore
from scipy.spatial.transform import Rotation

RNG = np.random.default_rng(7)


def yaw_quat(deg: float) -> np.ndarray:
    h = np.radians(deg) / 2
    return np.array([0.0, np.sin(h), 0.0, np.cos(h)])


# --- binary and JSON frames -------------------------------------------------------------


def test_binary_layout_matches_the_protocol_byte_for_byte():
    J = 3
    rot = RNG.normal(size=(J, 4)).astype(np.float32)
    pos = RNG.normal(size=(J, 3)).astype(np.float32)
    # Packed by hand from the protocol text: uint32 seq | f32 t | f32[3] root | f32[4J] | f32[3J]
    data = struct.pack("<If", 41, 0.6833) + struct.pack("<3f", 1.0, 0.9, -2.5)
    data += rot.astype("<f4").tobytes() + pos.astype("<f4").tobytes()
    assert len(data) == 8 + 12 + 16 * J + 12 * J
    f = decode_binary_frame(data, J, positions=True)
    assert f.seq == 41 and f.t == pytest.approx(0.6833, abs=1e-6)
    np.testing.assert_allclose(f.root_pos, [1.0, 0.9, -2.5], atol=1e-6)
    np.testing.assert_array_equal(f.local_rot, rot)
    np.testing.assert_array_equal(f.positions, pos)
    no_pos = decode_binary_frame(data[: 8 + 12 + 16 * J], J, positions=False)
    assert no_pos.positions is None
    np.testing.assert_array_equal(no_pos.local_rot, rot)


def test_binary_roundtrip_and_wrong_size_is_a_protocol_error():
    f = Frame(7, 0.1, np.array([1.0, 2.0, 3.0]), cq.normalize(RNG.normal(size=(5, 4))), None)
    back = decode_binary_frame(encode_binary_frame(f), 5, positions=False)
    np.testing.assert_allclose(back.local_rot, f.local_rot, atol=1e-6)
    with pytest.raises(StreamProtocolError, match="expected 100"):
        decode_binary_frame(encode_binary_frame(f)[:-4], 5, positions=False)
    with pytest.raises(StreamProtocolError):
        decode_binary_frame(encode_binary_frame(f), 5, positions=True)


def test_decoding_without_numpy_gives_the_same_numbers(monkeypatch):
    f = Frame(3, 0.05, np.array([0.5, 1.0, 0.0]), cq.normalize(RNG.normal(size=(4, 4))), RNG.normal(size=(4, 3)))
    data = encode_binary_frame(f)
    msg = {"type": "frame", "seq": 3, "t": 0.05, "root": [0.5, 1.0, 0.0], "rot": f.local_rot.tolist()}
    with_np = decode_binary_frame(data, 4, positions=True)
    monkeypatch.setattr(frames_mod, "_np", None)
    plain = decode_binary_frame(data, 4, positions=True)
    plain_json = frame_from_json(msg)
    assert isinstance(plain.local_rot, tuple) and isinstance(plain.local_rot[0], tuple)
    np.testing.assert_allclose(np.array(plain.local_rot), with_np.local_rot)
    np.testing.assert_allclose(np.array(plain.positions), with_np.positions)
    np.testing.assert_allclose(np.array(plain_json.local_rot), f.local_rot)
    with pytest.raises(StreamProtocolError):
        frame_from_json({"seq": 1, "t": 0.0, "root": [0, 0], "rot": []})


def test_json_frame_decoding_and_errors():
    f = frame_from_json({"type": "frame", "seq": 2, "t": 1 / 30, "root": [0, 1, 2], "rot": [[0, 0, 0, 1]] * 2})
    assert f.seq == 2 and f.local_rot.shape == (2, 4) and f.positions is None
    with pytest.raises(StreamProtocolError, match="malformed"):
        frame_from_json({"seq": 2, "root": [0, 1, 2], "rot": []})


# --- conventions --------------------------------------------------------------------------


def test_yaw_90_turns_forward_to_the_left_in_source_unity_and_unreal():
    q = yaw_quat(90.0)
    # Source: forward +Z, left +X.
    np.testing.assert_allclose(cq.rotate(q, np.array([0.0, 0.0, 1.0])), [1, 0, 0], atol=1e-12)
    # Unity: forward +Z, right +X, so left is -X. Scipy applies the standard formula engines use.
    qu = quats_to_unity(q)
    np.testing.assert_allclose(qu, [0, -np.sin(np.pi / 4), 0, np.cos(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(qu).apply([0, 0, 1]), [-1, 0, 0], atol=1e-12)
    # Unreal: forward +X, right +Y, so left is -Y.
    qr = quats_to_unreal(q)
    np.testing.assert_allclose(Rotation.from_quat(qr).apply([1, 0, 0]), [0, -1, 0], atol=1e-12)


def test_pitch_and_positions_on_known_cases():
    # +90° about the character's left axis (+X) tips forward down in every convention.
    pitch = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_quat()
    np.testing.assert_allclose(Rotation.from_quat(pitch).apply([0, 0, 1]), [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(quats_to_unity(pitch)).apply([0, 0, 1]), [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(quats_to_unreal(pitch)).apply([1, 0, 0]), [0, 0, -1], atol=1e-12)
    # A point 1 m to the left, 2 m up, 3 m ahead.
    p = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(positions_to_unity(p), [-1, 2, 3])
    np.testing.assert_allclose(positions_to_unreal(p), [300, -100, 200])


@pytest.mark.parametrize(
    "to_pos,to_quat", [(positions_to_unity, quats_to_unity), (positions_to_unreal, quats_to_unreal)]
)
def test_rotated_vectors_commute_with_the_conversion(to_pos, to_quat):
    q = cq.normalize(RNG.normal(size=(200, 4)))
    v = RNG.normal(size=(200, 3))
    lhs = Rotation.from_quat(to_quat(q)).apply(to_pos(v))
    rhs = to_pos(Rotation.from_quat(q).apply(v))
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)
    # Composition is preserved too: conv(a*b) == conv(a)*conv(b)
    a, b = q[:100], q[100:]
    np.testing.assert_allclose(
        np.abs(np.sum(to_quat(cq.mul(a, b)) * cq.mul(to_quat(a), to_quat(b)), axis=-1)), 1.0, atol=1e-9
    )


def test_forward_kinematics_commutes_with_conversion_on_a_cmu_clip(cmu_clips):
    clip = cmu_clips["16_21"]
    sk = clip.skeleton
    parents = [int(p) for p in sk.parents]
    rot, root = clip.local_rot[::10], clip.root_pos[::10]
    world, _ = cq.forward_kinematics(parents, root, rot, sk.offsets)
    np.testing.assert_allclose(world, clip.global_positions()[::10], atol=1e-9)  # client FK == service FK
    for to_pos, to_quat, to_frame, to_skeleton in (
        (positions_to_unity, quats_to_unity, frame_to_unity, skeleton_to_unity),
        (positions_to_unreal, quats_to_unreal, frame_to_unreal, skeleton_to_unreal),
    ):
        converted, _ = cq.forward_kinematics(parents, to_pos(root), to_quat(rot), to_pos(sk.offsets))
        np.testing.assert_allclose(converted, to_pos(world), atol=1e-7)
        f = to_frame(Frame(0, 0.0, root[0], rot[0], world[0]))
        np.testing.assert_allclose(f.positions, to_pos(world[0]))
        np.testing.assert_allclose(f.local_rot, to_quat(rot[0]))
        # The skeleton converts with the same rule: FK of converted skeleton + frame = converted FK.
        engine_sk = to_skeleton(_client_skeleton(sk))
        offsets = np.array([j.offset for j in engine_sk.joints])
        fk, _ = cq.forward_kinematics(engine_sk.parents, f.root_pos, f.local_rot, offsets)
        np.testing.assert_allclose(fk, f.positions, atol=1e-7)


# --- BVH writer ---------------------------------------------------------------------------


def _client_skeleton(sk) -> Skeleton:
    return Skeleton(
        [Joint(n, int(p), tuple(map(float, o))) for n, p, o in zip(sk.names, sk.parents, sk.offsets, strict=True)]
    )


@pytest.mark.parametrize("units,scale", [("cm", 0.01), ("m", 1.0)])
def test_bvh_writer_roundtrips_through_the_service_reader(cmu_clips, tmp_path, units, scale):
    clip = cmu_clips["16_11"]
    n = 120
    frames = [Frame(i, i / clip.fps, clip.root_pos[i], clip.local_rot[i]) for i in range(n)]
    path = write_bvh(tmp_path / f"rec_{units}.bvh", _client_skeleton(clip.skeleton), frames, clip.fps, units=units)
    back = load_bvh(path, scale=scale)
    assert back.num_frames == n and back.fps == pytest.approx(clip.fps, rel=1e-6)
    assert list(back.skeleton.names) == list(clip.skeleton.names)
    assert back.skeleton.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    err = np.abs(back.global_positions() - clip.global_positions()[:n]).max()
    assert err < 1e-4, f"round-trip joint position error {err:.2e} m"


def test_bvh_writer_handles_non_preorder_joint_order(tmp_path):
    # Joint indices not in depth-first order: channels must follow the written hierarchy.
    sk = Skeleton(
        [
            Joint("Hips", -1, (0, 0, 0)),
            Joint("LeftLeg", 0, (0.1, -0.4, 0)),
            Joint("Spine", 0, (0, 0.3, 0)),
            Joint("LeftFoot", 1, (0, -0.4, 0)),
        ]
    )
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    rot[1] = Rotation.from_euler("x", 30, degrees=True).as_quat()
    rot[2] = Rotation.from_euler("z", -20, degrees=True).as_quat()
    f = Frame(0, 0.0, np.array([0.0, 1.0, 0.0]), rot)
    back = load_bvh(write_bvh(tmp_path / "o.bvh", sk, [f, f], 30.0), scale=0.01)
    expected, _ = cq.forward_kinematics(sk.parents, f.root_pos, rot, np.array([j.offset for j in sk.joints]))
    got = {n: back.global_positions()[0, i] for i, n in enumerate(back.skeleton.names)}
    for i, j in enumerate(sk.joints):
        np.testing.assert_allclose(got[j.name], expected[i], atol=1e-5)


def test_bvh_writer_rejects_bad_input(tmp_path):
    sk = Skeleton([Joint("Hips", -1, (0, 0, 0))])
    with pytest.raises(InvalidInputError):
        write_bvh(tmp_path / "x.bvh", sk, [], 60.0)
    with pytest.raises(InvalidInputError):
        write_bvh(tmp_path / "x.bvh", sk, [Frame(0, 0, [0, 0, 0], [[0, 0, 0, 1]])], 60.0, units="inch")


def test_euler_zyx_matches_scipy():
    q = cq.normalize(RNG.normal(size=(500, 4)))
    ours = cq.to_euler("ZYX", q)
    np.testing.assert_allclose(Rotation.from_euler("ZYX", ours, degrees=True).as_quat() * 0 + 1, 1)
    back = Rotation.from_euler("ZYX", ours, degrees=True)
    assert np.all((Rotation.from_quat(q).inv() * back).magnitude() < 1e-9)


# --- PosePlayer ---------------------------------------------------------------------------

FPS = 60.0
DT = 1.0 / FPS
SPEED = 1.4  # m/s along +Z
TURN = np.radians(90.0)  # rad/s about +Y, applied to joint 1


def true_frame(seq: int) -> Frame:
    t = seq * DT
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    rot[1] = yaw_quat(np.degrees(TURN * t))
    return Frame(seq, t, np.array([0.0, 0.9, SPEED * t]), rot)


def play(player: PosePlayer, arrivals: np.ndarray, tick_hz: float = 144.0, until: float | None = None):
    """Push frames at their arrival times and sample at tick_hz; returns the poses."""
    order = np.argsort(arrivals, kind="stable")
    end = until if until is not None else float(arrivals.max()) + 0.1
    poses, k = [], 0
    for now in np.arange(0.0, end, 1.0 / tick_hz):
        while k < len(order) and arrivals[order[k]] <= now:
            player.push(true_frame(int(order[k])), float(arrivals[order[k]]))
            k += 1
        pose = player.sample(float(now))
        if pose is not None:
            poses.append((float(now), pose))
    return poses


def assert_pose_is_exact(pose):
    # The root moves linearly and joint 1 turns at a constant rate, so lerp/slerp are exact.
    np.testing.assert_allclose(pose.root_pos, [0.0, 0.9, SPEED * pose.t], atol=1e-9)
    angle = 2 * np.arctan2(pose.local_rot[1, 1], pose.local_rot[1, 3])
    wrapped = (angle - TURN * pose.t + np.pi) % (2 * np.pi) - np.pi
    assert abs(wrapped) < 1e-6


def test_player_without_jitter_settles_at_the_minimum_delay_and_interpolates_exactly():
    n = 240
    arrivals = 0.2 + np.arange(n) * DT
    player = PosePlayer(FPS)
    poses = play(player, arrivals, until=0.2 + (n - 3) * DT)
    steady = [p for now, p in poses if now > 0.3]
    assert all(not p.extrapolated and not p.held for p in steady)
    assert steady[-1].delay_s == pytest.approx(1.25 * DT, abs=1e-9)
    for now, p in poses:
        if now > 0.3:
            assert p.t == pytest.approx(now - 0.2 - 1.25 * DT, abs=1e-9)
            assert_pose_is_exact(p)
    assert player.buffered <= 4  # old frames are released


def test_player_absorbs_jitter_by_raising_the_delay_within_bounds():
    n = 360
    rng = np.random.default_rng(1)
    jitter = rng.uniform(0.0, 0.6 * DT, n)  # arrivals up to 0.6 frame late
    arrivals = 0.1 + np.arange(n) * DT + jitter
    player = PosePlayer(FPS)
    poses = play(player, arrivals, until=0.1 + (n - 3) * DT)
    steady = [p for now, p in poses if now > 1.0]
    delays = np.array([p.delay_s for p in steady])
    assert np.all(delays >= 1.25 * DT - 1e-9) and np.all(delays <= 2.0 * DT + 1e-9)
    assert delays.mean() > 1.4 * DT  # it did adapt above the minimum
    bad = sum(p.extrapolated or p.held for p in steady)
    assert bad / len(steady) < 0.01, f"{bad} of {len(steady)} samples extrapolated or held"
    for p in steady:
        assert_pose_is_exact(p)
    times = np.array([p.t for _, p in poses])
    assert np.all(np.diff(times) >= 0)  # the playhead never runs backwards


def test_player_caps_the_delay_and_flags_extrapolation_under_heavy_jitter():
    n = 300
    rng = np.random.default_rng(2)
    arrivals = np.arange(n) * DT + rng.exponential(1.5 * DT, n)
    player = PosePlayer(FPS)
    poses = play(player, arrivals, until=(n - 3) * DT)
    steady = [p for now, p in poses if now > 1.0]
    assert max(p.delay_s for p in steady) <= 2.0 * DT + 1e-9
    assert any(p.delay_s == pytest.approx(2.0 * DT) for p in steady)
    flagged = [p for p in steady if p.extrapolated]
    assert flagged, "heavy jitter must force some extrapolation"
    for p in flagged:  # extrapolation continues the motion (linear root), within one frame
        assert_pose_is_exact(p)
    assert player.samples_extrapolated == sum(p.extrapolated for _, p in poses)


@pytest.mark.parametrize("per_message", [2, 4, 8])
def test_player_times_a_message_of_several_frames_by_its_first(per_message):
    """Frames of one message arrive together, the later ones early: the player anchors on when
    the message was sent (its first frame's time), so a late first message is caught up with as
    with one frame a message, and the buffer does not run dry between messages."""
    n = 480
    first = np.arange(n) // per_message * per_message  # each frame's message's first frame
    arrivals = first * DT + np.where(first == 0, 0.03, 0.0)  # the first message 30 ms late
    arrivals += np.random.default_rng(per_message).uniform(0.0, 0.002, n)[first]  # jitter per message
    player = PosePlayer(FPS)
    order = np.argsort(arrivals, kind="stable")
    poses, k = [], 0
    for now in np.arange(0.0, float(arrivals.max()), 1.0 / 144.0):
        while k < n and arrivals[order[k]] <= now:
            seq = int(order[k])
            frame = true_frame(seq)
            frame.message_t = float(first[seq] * DT)
            player.push(frame, float(arrivals[seq]))
            k += 1
        pose = player.sample(float(now))
        if pose is not None:
            poses.append((float(now), pose))
    steady = [(now, p) for now, p in poses if now > 6.0]
    lag = np.array([now - p.t for now, p in steady])
    assert lag.max() < 2.0 * DT + 0.003  # caught up: the first message's 30 ms are gone
    assert not any(p.extrapolated or p.held for _, p in steady)


def test_player_drops_stale_and_duplicate_frames():
    player = PosePlayer(FPS)
    for seq in range(10):
        assert player.push(true_frame(seq), seq * DT)
    assert not player.push(true_frame(9), 9 * DT)  # duplicate
    player.sample(9 * DT)  # playhead at 9 dt - 1.25 dt
    assert not player.push(true_frame(5), 9.5 * DT)  # arrived after the playhead passed it
    assert player.push(true_frame(10), 10 * DT)
    assert player.frames_dropped_stale == 2 and player.frames_pushed == 11


def test_player_holds_when_the_stream_stalls_and_when_it_ends():
    player = PosePlayer(FPS)
    for seq in range(20):
        player.push(true_frame(seq), seq * DT)
    last_t = 19 * DT
    p = player.sample(19 * DT + 1.25 * DT + 0.5 * DT)  # half a frame past the newest
    assert p.extrapolated and not p.held and p.t == pytest.approx(last_t + 0.5 * DT)
    assert_pose_is_exact(p)
    p = player.sample(19 * DT + 1.25 * DT + 5 * DT)  # far past: hold at the extrapolation limit
    assert p.held and not p.extrapolated and p.t == pytest.approx(last_t + DT)
    player2 = PosePlayer(FPS)
    for seq in range(20):
        player2.push(true_frame(seq), seq * DT)
    player2.finish()
    p = player2.sample(1.0)
    assert p.held and p.t == pytest.approx(last_t)
    assert_pose_is_exact(p)
    assert PosePlayer(FPS).sample(0.0) is None


def test_player_plays_an_asap_burst_at_realtime():
    # All frames arrive within 30 ms (pace="asap"): play back at the stream's own rate.
    n = 120
    arrivals = np.linspace(0.0, 0.03, n)
    player = PosePlayer(FPS)
    poses = play(player, arrivals, until=1.5)
    mid = [(now, p) for now, p in poses if 0.1 < now < 1.9]
    for now, p in mid:
        assert p.t == pytest.approx(now - 1.25 * DT, abs=1e-9)
        assert not p.extrapolated


def test_player_rejects_bad_settings():
    with pytest.raises(InvalidInputError):
        PosePlayer(FPS, min_delay_frames=2.5, max_delay_frames=2.0)


# --- request models, error mapping, stream state ------------------------------------------


def test_request_json_shape_and_validation():
    request = SpliceRequest(
        "walk", 3, StartPose((1, 0, 2), 90), Character(1.6), left=HandTask("reach", (0.3, 1.2, 1.5), 1.25)
    )
    assert request.to_json() == {
        "locomotion": "walk",
        "duration_s": 3.0,
        "start": {"position": [1.0, 0.0, 2.0], "heading_deg": 90.0},
        "character": {"height_m": 1.6},
        "left": {
            "action": "reach",
            "target": [0.3, 1.2, 1.5],
            "contact_time_s": 1.25,
            "start_time_s": None,
            "hold_s": None,
        },
        "right": None,
        "on_unreachable": "error",
    }
    # the README's positional form
    short = SpliceRequest("walk", 4.0, left=HandTask("reach", (0.6, 1.3, 2.6))).to_json()
    assert short["left"]["target"] == [0.6, 1.3, 2.6] and short["start"] == {"position": [0.0] * 3, "heading_deg": 0.0}
    with pytest.raises(InvalidInputError, match="finite"):
        SpliceRequest("walk", left=HandTask("reach", (0.3, float("nan"), 1.5))).to_json()
    with pytest.raises(InvalidInputError):
        SpliceRequest("walk", start=StartPose((0, 0))).to_json()


def test_quaternions_and_kinematics_agree_with_the_service(cmu_clips):
    from motionsplice.core import quat as sq
    from motionsplice.core.kinematics import forward_kinematics

    a, b = cq.normalize(RNG.normal(size=(50, 4))), cq.normalize(RNG.normal(size=(50, 4)))
    v = RNG.normal(size=(50, 3))
    np.testing.assert_allclose(cq.mul(a, b), sq.mul(a, b), atol=1e-12)
    np.testing.assert_allclose(cq.rotate(a, v), sq.rotate(a, v), atol=1e-12)
    for t in (0.0, 0.3, 1.0):
        dot = np.abs(np.sum(cq.slerp(a, b, t) * sq.slerp(a, b, t), axis=-1))  # q and -q: one rotation
        np.testing.assert_allclose(dot, 1.0, atol=1e-9)
    clip = cmu_clips["16_21"]
    sk, root, rot = clip.skeleton, clip.root_pos[::20], clip.local_rot[::20]
    ours = cq.forward_kinematics([int(p) for p in sk.parents], root, rot, sk.offsets)
    theirs = forward_kinematics(sk.parents, root, rot, sk.offsets)
    for mine, service in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(mine, service, atol=1e-9)


@pytest.mark.parametrize(
    "status,code,cls",
    [
        (422, "invalid_request", InvalidRequestError),
        (422, "unreachable_target", UnreachableTargetError),
        (401, "unauthorized", AuthError),
        (404, "unknown_clip", NotFoundError),
        (429, "rate_limited", RateLimitedError),
        (503, "not_ready", UnavailableError),
    ],
)
def test_api_errors_map_server_codes(status, code, cls):
    err = api_error_from_response(status, {"error": {"code": code, "message": "m", "details": {"k": 1}}}, "2")
    assert type(err) is cls and err.code == code and err.status == status and err.details == {"k": 1}
    assert f"[{code}, HTTP {status}] m" == str(err)


def test_stream_errors_map_close_codes():
    assert isinstance(stream_error_from_close(1008, "bad", "bad_message", "nope"), StreamRejectedError)
    busy = stream_error_from_close(1013, "full")
    assert isinstance(busy, StreamBusyError) and busy.code == "try_again_later" and busy.close_code == 1013


def test_resume_start_message_replays_acknowledged_updates():
    core = _StreamCore({"locomotion": "walk"}, StreamOptions(encoding="json", pace="asap", resume=True))
    assert json.loads(core.start_message())["resume"] is None
    core.connected_once = True
    core.on_message(json.dumps({"type": "header", "fps": 60, "frame_count": 10, "skeleton": {"joints": []}}))
    for seq in range(4):
        core.on_message(json.dumps({"type": "frame", "seq": seq, "t": seq / 60, "root": [0, 0, 0], "rot": []}))
    core.pending.append(("left", [0.1, 1.0, 0.5]))
    core.on_message(json.dumps({"type": "ack", "seq": 6, "hand": "left", "target": [0.1, 1.0, 0.5]}))
    core.pending.append(("right", [0.2, 1.1, 0.4]))  # sent, never acknowledged
    core.on_message(json.dumps({"type": "frame", "seq": 2, "t": 0, "root": [0, 0, 0], "rot": []}))
    assert core.duplicates_skipped == 1 and [f.seq for f in core.ready] == [0, 1, 2, 3]
    start = json.loads(core.start_message())
    assert start["resume"] == {
        "from_seq": 4,
        "updates": [
            {"at_seq": 6, "hand": "left", "target": [0.1, 1.0, 0.5]},
            {"at_seq": 4, "hand": "right", "target": [0.2, 1.1, 0.4]},
        ],
    }
    with pytest.raises(InvalidInputError):
        StreamOptions(encoding="msgpack")


def _binary_record(seq: int, joints: int) -> bytes:
    return struct.pack(f"<If{3 + 4 * joints}f", seq, seq / 60, *([0.0] * 3), *([0.0, 0.0, 0.0, 1.0] * joints))


def test_a_message_of_several_frames_hands_out_each_once_in_order():
    """Binary records back to back and a JSON "frames" message both give frames one by one;
    a resumed connection's repeats inside a message are skipped."""
    header = {"type": "header", "fps": 60, "frame_count": 9, "positions": False, "skeleton": {"joints": []}}
    core = _StreamCore({"locomotion": "walk"}, StreamOptions(frames_per_message=3))
    assert json.loads(core.start_message())["frames_per_message"] == 3
    assert "frames_per_message" not in json.loads(_StreamCore({}, StreamOptions()).start_message())
    core.on_message(json.dumps(header))
    core.on_message(b"".join(_binary_record(s, 0) for s in (0, 1, 2)))
    frames = [{"type": "frame", "seq": s, "t": s / 60, "root": [0, 0, 0], "rot": []} for s in (1, 2, 3, 4)]
    core.on_message(json.dumps({"type": "frames", "frames": frames}))
    core.on_message(json.dumps({"type": "frames", "frames": [dict(frames[-1], seq=5, t=5 / 60)]}))
    assert core.duplicates_skipped == 2 and [f.seq for f in core.ready] == [0, 1, 2, 3, 4, 5]
    # each frame knows when its message was sent (its first frame's time; one frame: its own)
    assert [f.message_t for f in core.ready] == [0.0, 0.0, 0.0, 1 / 60, 1 / 60, None]
    with pytest.raises(StreamProtocolError):
        core.on_message(_binary_record(5, 0)[:-4])  # not a whole number of records
    with pytest.raises(StreamProtocolError):
        core.on_message(json.dumps({"type": "frames", "frames": "nope"}))
    for bad in (0, 31, 2.0, True, "4"):
        with pytest.raises(InvalidInputError):
            StreamOptions(frames_per_message=bad)
    assert StreamOptions(frames_per_message=np.int64(4)).frames_per_message == 4


def test_an_unacknowledged_update_past_the_end_is_not_replayed():
    core = _StreamCore({"locomotion": "walk"}, StreamOptions(resume=True))
    core.connected_once = True
    core.on_message(json.dumps({"type": "header", "fps": 60, "frame_count": 3, "skeleton": {"joints": []}}))
    for seq in range(3):
        core.on_message(json.dumps({"type": "frame", "seq": seq, "t": seq / 60, "root": [0, 0, 0], "rot": []}))
    core.pending.append(("left", [0.1, 1.0, 0.5]))
    assert json.loads(core.start_message())["resume"] == {"from_seq": 3, "updates": []}
    assert core.rejected_updates[0].error["code"] == "too_late"


def test_the_rest_client_and_frame_decoding_work_without_numpy():
    code = (
        "import sys; sys.modules['numpy'] = None\n"
        "import motionsplice_client as m\n"
        "f = m.Frame(4, 0.5, (1.0, 2.0, 3.0), ((0.0, 0.0, 0.0, 1.0),))\n"
        "g = m.decode_binary_frame(m.encode_binary_frame(f), 1, positions=False)\n"
        "assert g.seq == 4 and g.root_pos == (1.0, 2.0, 3.0) and g.local_rot == ((0.0, 0.0, 0.0, 1.0),), g\n"
        "m.SpliceClient('http://127.0.0.1:9').close()\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_resume_decisions_follow_the_close_code():
    from motionsplice_client.stream import _worth_retrying

    core = _StreamCore({"locomotion": "walk"}, StreamOptions(resume=True, max_resumes=2))
    core.error = ("client_too_slow", "the client accepted no message for 5 s")
    assert core.can_resume(1013) and core.can_resume(None) and core.can_resume(1001)
    assert not core.can_resume(1008) and not core.can_resume(1011) and not core.can_resume(1003)
    core.resumes = 2
    assert not core.can_resume(None)  # budget spent
    assert _worth_retrying(stream_error_from_close(1013, "", "server_full", "full"))
    assert _worth_retrying(stream_error_from_close(None, "connection dropped"))
    assert not _worth_retrying(stream_error_from_close(1008, "", "invalid_resume", "bad"))
    assert not _worth_retrying(api_error_from_response(401, {"error": {"code": "unauthorized", "message": ""}}))
    assert _worth_retrying(api_error_from_response(503, {"error": {"code": "not_ready", "message": ""}}))
    assert not _StreamCore({}, StreamOptions(resume=False)).can_resume(None)


def test_retry_policy_backs_off_and_honours_retry_after():
    from motionsplice_client import RetryPolicy

    policy = RetryPolicy(attempts=4, backoff_s=0.1, max_backoff_s=1.0)
    waits = [policy.delay_s(i) for i in range(6)]
    assert all(0.05 <= w <= 1.0 for w in waits) and waits[5] >= 0.5  # doubles, jittered, capped
    assert policy.delay_s(0, "0.7") == 0.7 and policy.delay_s(0, "30") == 1.0
    assert 0.05 <= policy.delay_s(0, "soon") <= 0.1


def test_a_header_whose_binary_layout_disagrees_is_rejected():
    core = _StreamCore({"locomotion": "walk"}, StreamOptions(encoding="binary"))
    joints = [{"name": "Hips", "parent": -1, "offset": [0, 0, 0]}, {"name": "Spine", "parent": 0, "offset": [0, 1, 0]}]
    header = {"type": "header", "fps": 60, "frame_count": 3, "skeleton": {"joints": joints}, "encoding": "binary"}
    core.on_message(json.dumps({**header, "layout": {"frame_bytes": 52}}))  # 8 + 12 + 16 * 2
    with pytest.raises(StreamProtocolError, match="52"):
        core.on_message(json.dumps({**header, "positions": True, "layout": {"frame_bytes": 52}}))


def test_player_recovers_latency_after_a_late_first_frame_without_a_pop():
    n = 300
    arrivals = 0.5 + np.arange(n) * DT
    arrivals[0] += 0.8 * DT  # the first frame was held up; the path is really 0.5 s
    player = PosePlayer(FPS)
    poses = play(player, arrivals, until=0.5 + (n - 3) * DT)
    late = [(now, p) for now, p in poses if now > 3.0]
    lags = np.array([now - p.t for now, p in late])
    np.testing.assert_allclose(lags, 0.5 + 1.25 * DT, atol=1e-6)  # the extra 0.8 frame is gone
    ticks = np.array([now for now, _ in poses])
    steps = np.diff([p.t for _, p in poses]) / np.diff(ticks)
    assert steps.max() <= 1.0 + 2 * player.catch_up_rate + 1e-6  # caught up smoothly, no jump
