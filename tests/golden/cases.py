"""The golden splices: fixed requests (built-in and CMU) whose frames must not change by accident.

`tests/test_golden.py` replays them; `python tests/golden/record.py` rewrites
`tests/golden/frames.npz` on purpose, when a change of behaviour is intended (say which in
the commit). Requests are in the API's JSON shape (docs/protocol.md).
"""

from __future__ import annotations

CASES: dict[str, dict] = {
    # -- built-in database ---------------------------------------------------------------------
    "builtin/walk_left_reach": {
        "request": {"locomotion": "walk", "left": {"action": "reach", "target": [0.6, 1.35, 2.0]}}
    },
    "builtin/walk_left_reach_high": {
        "request": {"locomotion": "walk", "left": {"action": "reach", "target": [0.45, 1.75, 2.4]}}
    },
    "builtin/walk_right_reach_low": {
        "request": {"locomotion": "walk", "right": {"action": "reach", "target": [-0.45, 0.97, 2.4]}}
    },
    "builtin/walk_reach_and_drink": {
        "request": {
            "locomotion": "walk",
            "left": {"action": "reach", "target": [0.6, 1.35, 2.0]},
            "right": {"action": "drink"},
        }
    },
    "builtin/walk_two_reaches": {
        "request": {
            "locomotion": "walk",
            "left": {"action": "reach", "target": [0.6, 1.35, 2.0]},
            "right": {"action": "reach", "target": [-0.6, 1.2, 3.0]},
        }
    },
    "builtin/walk_reach_and_punch": {
        "request": {
            "locomotion": "walk",
            "left": {"action": "reach", "target": [0.6, 1.35, 2.0]},
            "right": {"action": "punch"},
        }
    },
    "builtin/walk_punch_drink": {
        "request": {
            "locomotion": "walk",
            "duration_s": 5.0,
            "left": {"action": "drink"},
            "right": {"action": "punch", "start_time_s": 1.0},
        }
    },
    "builtin/walk_knock": {
        "request": {"locomotion": "walk", "duration_s": 3.0, "right": {"action": "knock", "start_time_s": 0.8}}
    },
    "builtin/walk_plain": {"request": {"locomotion": "walk", "duration_s": 3.0}},
    "builtin/run_punch": {"request": {"locomotion": "run", "right": {"action": "punch"}}},
    "builtin/run_left_reach": {
        "request": {"locomotion": "run", "left": {"action": "reach", "target": [0.6, 1.35, 4.0]}}
    },
    "builtin/idle_drink_knock": {
        "request": {"locomotion": "idle", "duration_s": 4.0, "left": {"action": "knock"}, "right": {"action": "drink"}}
    },
    "builtin/idle_reach_earliest": {
        "request": {"locomotion": "idle", "duration_s": 3.0, "left": {"action": "reach", "target": [0.45, 1.4, 0.3]}}
    },
    "builtin/idle_two_reaches_timed": {
        "request": {
            "locomotion": "idle",
            "duration_s": 3.0,
            "left": {"action": "reach", "target": [0.45, 1.4, 0.3], "contact_time_s": 2.0},
            "right": {"action": "reach", "target": [-0.4, 1.1, 0.35], "contact_time_s": 1.5},
        }
    },
    "builtin/walk_clamped": {
        "request": {
            "locomotion": "walk",
            "left": {"action": "reach", "target": [0.6, 3.5, 2.0]},
            "on_unreachable": "clamp",
        }
    },
    "builtin/walk_short_character_placed": {
        "request": {
            "locomotion": "walk",
            "start": {"position": [1.0, 0.0, -2.0], "heading_deg": 90.0},
            "character": {"height_m": 1.5},
            "left": {"action": "reach", "target": [3.0, 1.05, -2.5]},
        }
    },
    "builtin/walk_resplice": {
        "request": {"locomotion": "walk", "left": {"action": "reach", "target": [0.6, 1.35, 2.0]}},
        "resplice": {"from_frame": 60, "hand": "left", "target": [0.55, 1.25, 2.6]},
    },
    # -- the CMU capture (tests/data/cmu_manifest.toml) ------------------------------------------
    "cmu/walk_plain": {"request": {"locomotion": "walk", "duration_s": 3.0}},
    "cmu/walk_drink": {"request": {"locomotion": "walk", "duration_s": 3.0, "right": {"action": "drink"}}},
    "cmu/run_drink": {"request": {"locomotion": "run", "duration_s": 3.0, "left": {"action": "drink"}}},
    "cmu/walk_punch_gesture": {
        "request": {"locomotion": "walk", "duration_s": 4.0, "right": {"action": "punch", "start_time_s": 1.0}}
    },
    "cmu/walk_punch_target_and_drink": {
        "request": {
            "locomotion": "walk",
            "left": {"action": "punch", "target": [0.0, 5.0, 0.0], "contact_time_s": 2.0},
            "right": {"action": "drink"},
            "on_unreachable": "clamp",
        }
    },
}

# Joints whose world positions are kept as the fingerprint (every FINGERPRINT_STEP-th frame).
FINGERPRINT_JOINTS = ("Hips", "Head", "Spine1", "LeftHand", "RightHand", "LeftForeArm", "RightForeArm", "LeftFoot")
FINGERPRINT_STEP = 2


def library_request(body: dict):
    """The library's request for an API JSON body."""
    from motionsplice.method.request import request_from_json

    return request_from_json(body)


def run_case(splicer, case: dict):
    """The finished clip of one case (a splice, then a resplice when the case names one)."""
    request = library_request(case["request"])
    result = splicer.splice(request)
    if "resplice" in case:
        r = case["resplice"]
        result = splicer.resplice(request, result, r["from_frame"], r["hand"], r["target"])
    return result.clip


def frames_digest(clip) -> str:
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for array in (clip.root_pos, clip.local_rot):
        h.update(np.ascontiguousarray(array, dtype="<f8").tobytes())
    return h.hexdigest()


def fingerprint(clip):
    import numpy as np

    joints = [clip.skeleton.index(name) for name in FINGERPRINT_JOINTS]
    return clip.global_positions()[::FINGERPRINT_STEP, joints].astype(np.float32)


def platform_tag() -> str:
    """What decides floating-point bits: numpy's version, the CPU features it dispatches on, and
    whether the compiled kernels (core/kernels.py, numba's version) or the numpy paths ran."""
    import platform

    import numpy as np
    from motionsplice.core import kernels

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # pragma: no cover - older numpy
        from numpy.core._multiarray_umath import __cpu_features__ as features
    on = ",".join(sorted(k for k, v in features.items() if v))
    if kernels.ENABLED:
        import numba

        return f"numpy {np.__version__} numba {numba.__version__} {platform.machine()} {on}"
    return f"numpy {np.__version__} kernels off {platform.machine()} {on}"
