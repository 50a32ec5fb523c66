"""REST contract tests against a real uvicorn server (tests/conftest_server.py), over httpx."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest
from motionsplice.core.clip import Clip
from motionsplice.core.skeleton import Skeleton
from motionsplice.errors import RequestError
from motionsplice.method.request import Limits
from service_ws_helpers import reachable_targets

FAR_AWAY = [60.0, 1.0, 1.0]
WALK: dict = {}  # walk 2 s, left hand reaching a reachable target (set by the client fixture)


@pytest.fixture(scope="module")
def client(live_server):
    request = {"locomotion": "walk", "duration_s": 2.0}
    target, _ = reachable_targets(live_server.base_url, request)
    WALK.update(request, left={"action": "reach", "target": target})
    with httpx.Client(base_url=live_server.base_url, timeout=60) as c:
        yield c


def error_of(response: httpx.Response) -> dict:
    body = response.json()
    assert set(body) == {"error"}, body
    assert set(body["error"]) == {"code", "message", "details"}
    assert body["error"]["message"]
    return body["error"]


def skeleton_from(payload: dict) -> Skeleton:
    joints = payload["joints"]
    return Skeleton(
        tuple(j["name"] for j in joints),
        np.array([j["parent"] for j in joints]),
        np.array([j["offset"] for j in joints]),
    )


# -- probes ----------------------------------------------------------------------------------
def test_health_and_ready_are_open_and_echo_request_ids(client):
    r = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
    assert r.status_code == 200 and r.json() == {"status": "ok"}
    assert r.headers["x-request-id"] == "abc-123"
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json() == {"status": "ready"}
    assert len(r.headers["x-request-id"]) >= 8  # generated when absent


def test_unknown_path_and_method_use_the_error_shape(client):
    assert error_of(client.get("/v1/nothing-here"))["code"] == "not_found"
    r = client.delete("/v1/clips")
    assert r.status_code == 405 and error_of(r)["code"] == "method_not_allowed"


# -- data -------------------------------------------------------------------------------------
def test_skeleton_has_parents_layers_and_a_consistent_rest_pose(client):
    body = client.get("/v1/skeleton").json()
    sk = skeleton_from(body)
    assert body["joints"][0]["parent"] == -1
    assert all(0 <= j["parent"] < i for i, j in enumerate(body["joints"]) if i)
    assert {j["layer"] for j in body["joints"]} == {"lower", "trunk", "left_arm", "right_arm"}
    np.testing.assert_allclose(np.array(body["rest_pose"]), sk.rest_positions(), atol=1e-5)
    assert body["height_m"] == pytest.approx(1.75, abs=1e-3)


def test_skeleton_scales_with_height(client):
    tall = client.get("/v1/skeleton", params={"height": 2.0}).json()
    short = client.get("/v1/skeleton", params={"height": 1.5}).json()
    ratio = (
        np.linalg.norm(np.array([j["offset"] for j in tall["joints"]]), axis=1)[1:].sum()
        / np.linalg.norm(np.array([j["offset"] for j in short["joints"]]), axis=1)[1:].sum()
    )
    assert ratio == pytest.approx(2.0 / 1.5, rel=1e-4)
    assert tall["height_m"] == pytest.approx(2.0, abs=1e-3)


@pytest.mark.parametrize("height", ["nan", "inf", "tall"])
@pytest.mark.parametrize("path", ["/v1/skeleton", "/v1/action-spaces/left"])
def test_heights_that_are_not_numbers_are_422(client, path, height):
    r = client.get(path, params={"height": height})
    assert r.status_code == 422 and error_of(r)["code"] == "validation_error"


@pytest.mark.parametrize("height", ["0.1", "9"])
@pytest.mark.parametrize("path", ["/v1/skeleton", "/v1/action-spaces/left"])
def test_heights_outside_the_limits_are_422_with_the_library_message(client, path, height):
    r = client.get(path, params={"height": height})
    assert r.status_code == 422 and error_of(r)["code"] == "height_out_of_range"
    with pytest.raises(RequestError) as library:  # the very message the splicer gives
        Limits().check_height(float(height))
    assert error_of(r)["message"] == str(library.value)
    assert error_of(r)["details"] == {"min_height_m": 0.5, "max_height_m": 2.5}


def test_clips_list_locomotion_and_actions(client):
    body = client.get("/v1/clips").json()
    loco = {c["id"]: c for c in body["locomotion"]}
    assert "walk" in loco and loco["walk"]["speed_mps"] > 0.3 and loco["walk"]["fps"] == 60
    assert loco["walk"]["duration_s"] > 0
    hands = {(a["hand"], a["id"]) for a in body["actions"]}
    assert ("left", "reach") in hands and ("right", "reach") in hands


def test_action_spaces_are_hulls_on_each_side_of_the_body(client):
    spaces = {}
    for hand in ("left", "right"):
        body = client.get(f"/v1/action-spaces/{hand}").json()
        vertices = np.array(body["vertices"])
        tetra = np.array(body["tetrahedra"])
        assert vertices.shape[1] == 3 and len(vertices) >= 4
        assert tetra.shape[1] == 4 and tetra.min() >= 0 and tetra.max() < len(vertices)
        np.testing.assert_allclose(body["bounds"], [vertices.min(0), vertices.max(0)], atol=1e-9)
        assert body["hand"] == hand and body["action"] == "reach"
        spaces[hand] = vertices
    # The character's left is +X: the left hand reaches further toward +X than the right.
    assert spaces["left"][:, 0].mean() > spaces["right"][:, 0].mean()


def test_action_space_scales_with_height(client):
    a = np.array(client.get("/v1/action-spaces/left", params={"height": 1.5}).json()["vertices"])
    b = np.array(client.get("/v1/action-spaces/left", params={"height": 1.8}).json()["vertices"])
    np.testing.assert_allclose(b, a * 1.8 / 1.5, rtol=1e-4, atol=1e-6)


def test_action_space_aligned_to_a_locomotion(client):
    body = client.get("/v1/action-spaces/right", params={"locomotion": "walk"}).json()
    assert body["locomotion"] == "walk" and len(body["vertices"]) >= 4
    r = client.get("/v1/action-spaces/right", params={"locomotion": "moonwalk"})
    assert r.status_code == 404 and error_of(r)["code"] == "unknown_locomotion"


def test_the_action_space_for_a_splices_context_holds_the_targets_that_splice_reaches(client):
    """GET /v1/action-spaces/left?locomotion=walk&other_action=punch is the hull the splice tests:
    points inside it, placed in the body's frame at the contact time, are reached."""
    params = {"locomotion": "walk", "other_action": "punch"}
    body = client.get("/v1/action-spaces/left", params=params).json()
    assert (body["locomotion"], body["other_action"]) == ("walk", "punch")
    vertices, tetrahedra = np.array(body["vertices"]), np.array(body["tetrahedra"])
    plain = client.post("/v1/splices", params={"include": "frames"}, json={"locomotion": "walk"}).json()
    joints = [j["name"] for j in client.get("/v1/skeleton").json()["joints"]]
    frame = plain["frames"][120]  # 2.0 s
    pos = np.array(frame["pos"])
    left_hip, right_hip = pos[joints.index("LeftUpLeg")], pos[joints.index("RightUpLeg")]
    forward = np.cross(left_hip - right_hip, [0.0, 1.0, 0.0])
    yaw = np.arctan2(forward[0], forward[2])
    origin = np.array([pos[0][0], 0.0, pos[0][2]])
    rng = np.random.default_rng(3)
    for tetra in rng.choice(len(tetrahedra), 3, replace=False):
        local = rng.dirichlet(np.ones(4)) @ vertices[tetrahedra[tetra]]  # inside the hull
        world = origin + np.array(
            [
                local[0] * np.cos(yaw) + local[2] * np.sin(yaw),
                local[1],
                -local[0] * np.sin(yaw) + local[2] * np.cos(yaw),
            ]
        )
        request = {
            "locomotion": "walk",
            "left": {"action": "reach", "target": world.tolist(), "contact_time_s": 2.0},
            "right": {"action": "punch", "start_time_s": 1.6},
        }
        r = client.post("/v1/splices", json=request)
        assert r.status_code == 200, r.text
        assert r.json()["report"]["hands"]["left"]["contact_error_m"] < 0.02
    r = client.get("/v1/action-spaces/left", params={"other_action": "punch"})
    assert r.status_code == 422 and "locomotion" in error_of(r)["message"]
    r = client.get("/v1/action-spaces/left", params={"locomotion": "walk", "other_action": "juggle"})
    assert r.status_code == 404 and error_of(r)["code"] == "unknown_action"


def test_requested_contact_time_is_honoured(client):
    body = {"locomotion": "idle", "duration_s": 3.0, "left": {"action": "reach", "contact_time_s": 1.5}}
    target, _ = reachable_targets(client.base_url.__str__().rstrip("/"), {"locomotion": "idle", "duration_s": 3.0})
    body["left"]["target"] = target
    r = client.post("/v1/splices", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["report"]["hands"]["left"]["contact_time_s"] == pytest.approx(1.5, abs=0.05)
    body["left"]["contact_time_s"] = -1
    assert client.post("/v1/splices", json=body).status_code == 422


def test_action_space_errors(client):
    r = client.get("/v1/action-spaces/left", params={"action": "juggle"})
    assert r.status_code == 404 and error_of(r)["code"] == "unknown_action"
    r = client.get("/v1/action-spaces/middle")
    assert r.status_code == 422 and error_of(r)["code"] == "validation_error"


# -- splices ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walk_splice(client):
    r = client.post("/v1/splices", params={"include": "frames"}, json=WALK)
    assert r.status_code == 200, r.text
    return r.json()


def test_splice_report_and_frames(client, walk_splice):
    report, frames = walk_splice["report"], walk_splice["frames"]
    assert report["fps"] == 60 and report["frame_count"] == len(frames)
    assert len(frames) >= 2.0 * 60
    assert [f["seq"] for f in frames] == list(range(len(frames)))
    assert frames[30]["t"] == pytest.approx(30 / 60, abs=1e-6)
    left = report["hands"]["left"]
    assert left["action"] == "reach" and left["reachable"] is True
    np.testing.assert_allclose(left["target"], WALK["left"]["target"], atol=1e-9)
    assert "right" not in report["hands"] or report["hands"]["right"] is None


def test_frame_positions_are_forward_kinematics_of_root_and_rotations(client, walk_splice):
    sk = skeleton_from(client.get("/v1/skeleton", params={"height": 1.75}).json())
    frames = walk_splice["frames"]
    clip = Clip(sk, np.array([f["root"] for f in frames]), np.array([f["rot"] for f in frames]), 60.0)
    np.testing.assert_allclose(clip.global_positions(), np.array([f["pos"] for f in frames]), atol=2e-4)


def test_the_character_walks_forward_from_its_start(client):
    body = dict(WALK, start={"position": [2.0, 0.0, -1.0], "heading_deg": 90.0}, left=None)
    frames = client.post("/v1/splices", params={"include": "frames"}, json=body).json()["frames"]
    start, end = np.array(frames[0]["root"]), np.array(frames[-1]["root"])
    assert np.linalg.norm(start[[0, 2]] - [2.0, -1.0]) < 0.3
    travel = end - start
    assert travel[0] > 1.0 and abs(travel[2]) < 0.5 * travel[0]  # heading 90 degrees faces +X


def test_splice_without_frames_omits_them(client):
    body = client.post("/v1/splices", json=WALK).json()
    assert "frames" not in body or body["frames"] is None
    assert body["id"].startswith("v1.")


def test_get_by_id_and_bvh(client, walk_splice, tmp_path):
    again = client.get(f"/v1/splices/{walk_splice['id']}", params={"include": "frames"})
    assert again.status_code == 200
    assert again.json()["frames"] == walk_splice["frames"]
    r = client.get(f"/v1/splices/{walk_splice['id']}.bvh")
    assert r.status_code == 200
    assert r.headers["content-disposition"].startswith("attachment;")
    assert r.content.startswith(b"HIERARCHY")
    from motionsplice.core.bvh import load_bvh

    path = tmp_path / "s.bvh"
    path.write_bytes(r.content)
    clip = load_bvh(path, scale=1.0)
    assert clip.num_frames == walk_splice["report"]["frame_count"]
    np.testing.assert_allclose(clip.root_pos[-1], walk_splice["frames"][-1]["root"], atol=1e-3)


def test_another_replica_answers_an_id_by_recomputing(walk_splice, secured_server):
    # Same MOTIONSPLICE_ID_SECRET, separate process and cache: it must recompute the same splice.
    r = httpx.get(
        f"{secured_server.base_url}/v1/splices/{walk_splice['id']}",
        params={"include": "frames"},
        headers=secured_server.auth_headers(),
        timeout=60,
    )
    assert r.status_code == 200
    assert r.json()["frames"] == walk_splice["frames"]


def test_tampered_and_unknown_ids_are_404(client, walk_splice):
    prefix, body, sig = walk_splice["id"].split(".")
    flipped = body[:-2] + ("A" if body[-2] != "A" else "B") + body[-1]
    for bad in (f"{prefix}.{flipped}.{sig}", "v1.abc.def", "nonsense", "x" * 5000):
        r = client.get(f"/v1/splices/{bad}")
        assert r.status_code == 404 and error_of(r)["code"] == "splice_not_found", bad
    assert client.get(f"/v1/splices/{prefix}.{flipped}.{sig}.bvh").status_code == 404


# -- splice errors ------------------------------------------------------------------------------
def post_raw(client, text: str) -> httpx.Response:
    return client.post("/v1/splices", content=text.encode(), headers={"content-type": "application/json"})


def test_unknown_clip_and_action(client):
    r = client.post("/v1/splices", json={"locomotion": "moonwalk"})
    assert r.status_code == 422 and error_of(r)["code"] == "unknown_locomotion"
    assert "walk" in error_of(r)["message"]
    r = client.post("/v1/splices", json={"locomotion": "walk", "right": {"action": "juggle"}})
    assert r.status_code == 422 and error_of(r)["code"] == "unknown_action"


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_targets_are_422(client, literal):
    r = post_raw(client, '{"locomotion": "walk", "left": {"action": "reach", "target": [0.4, ' + literal + ", 1.0]}}")
    assert r.status_code == 422 and error_of(r)["code"] == "validation_error"
    json.dumps(r.json(), allow_nan=False)  # the echo of the bad input is still valid JSON


@pytest.mark.parametrize(
    "patch",
    [
        {"duration_s": 0},
        {"duration_s": -1},
        {"duration_s": "long"},
        {"left": {"action": "reach", "target": [1, 2]}},
        {"left": {"action": "reach", "target": [1, 2, 3, 4]}},
        {"left": {"action": "reach", "target": ["a", 2, 3]}},
        {"start": {"position": [0, 0, 0], "heading_deg": 1e6}},
        {"character": {"height_m": 0}},
        {"left": {"action": "reach", "pad": 1}},
        {"on_unreachable": "ignore"},
        {"middle": {"action": "reach"}},
        {"locomotion": "../../etc/passwd"},
    ],
)
def test_invalid_requests_are_422(client, patch):
    r = client.post("/v1/splices", json={"locomotion": "walk", **patch})
    assert r.status_code == 422 and error_of(r)["code"] == "validation_error", r.text


@pytest.mark.parametrize(
    ("patch", "code", "details"),
    [
        ({"duration_s": 100}, "duration_too_long", {"max_duration_s": 60}),
        ({"duration_s": 1e9}, "duration_too_long", {"max_duration_s": 60}),
        ({"character": {"height_m": 7}}, "height_out_of_range", {"min_height_m": 0.5, "max_height_m": 2.5}),
        ({"character": {"height_m": 0.3}}, "height_out_of_range", {"min_height_m": 0.5, "max_height_m": 2.5}),
    ],
)
def test_requests_beyond_the_server_limits(client, patch, code, details):
    # Schema-valid, refused by the library's Limits (the server's settings; defaults here).
    r = client.post("/v1/splices", json={"locomotion": "walk", **patch})
    assert r.status_code == 422 and error_of(r)["code"] == code
    assert error_of(r)["details"] == details


def test_unreachable_target_error_and_clamp(client):
    r = client.post("/v1/splices", json={**WALK, "left": {"action": "reach", "target": FAR_AWAY}})
    assert r.status_code == 422
    err = error_of(r)
    assert err["code"] == "target_unreachable"
    assert err["details"]["hand"] == "left" and err["details"]["distance_m"] > 0.5
    assert len(err["details"]["nearest"]) == 3
    r = client.post(
        "/v1/splices", json={**WALK, "left": {"action": "reach", "target": FAR_AWAY}, "on_unreachable": "clamp"}
    )
    assert r.status_code == 200, r.text
    assert r.json()["report"]["hands"]["left"]["reachable"] is False


@pytest.mark.parametrize("text", ["{bad json", "", "[1, 2", '{"locomotion": "walk",}'])
def test_bad_json_is_400(client, text):
    r = post_raw(client, text)
    assert r.status_code in (400, 422)
    assert error_of(r)["code"] in ("invalid_json", "validation_error")
    if text.strip():
        assert r.status_code == 400 and error_of(r)["code"] == "invalid_json"


def test_json_that_is_not_an_object_is_422(client):
    assert post_raw(client, "[1, 2, 3]").status_code == 422


def test_oversized_bodies_are_413(client):
    padding = " " * (70 * 1024)
    r = post_raw(client, '{"locomotion": "walk"' + padding + "}")
    assert r.status_code == 413 and error_of(r)["code"] == "body_too_large"

    def chunks():  # no Content-Length: the limit must hold while streaming too
        yield b'{"locomotion": "walk"'
        for _ in range(80):
            yield b" " * 1024
        yield b"}"

    r = client.post("/v1/splices", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and error_of(r)["code"] == "body_too_large"


def test_metrics_count_requests_by_route_template(client, walk_splice):
    client.get(f"/v1/splices/{walk_splice['id']}")
    text = client.get("/metrics").text
    assert 'motionsplice_http_requests_total{method="POST",route="/v1/splices",status="200"}' in text
    assert 'route="/v1/splices/{splice_id}"' in text
    assert "motionsplice_splice_compute_seconds_count" in text
    assert walk_splice["id"] not in text  # no per-id label explosion
