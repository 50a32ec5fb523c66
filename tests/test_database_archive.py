"""The baked .npz archive reproduces the database it was made from, array for array."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest
from motionsplice.data.archive import load_database_archive, save_database
from motionsplice.errors import ManifestError


@pytest.fixture(scope="module")
def builtin_db():
    from motionsplice.data.builtin.database import build_builtin_database

    return build_builtin_database()


def _assert_clips_equal(a, b):
    assert a.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(a.skeleton.parents, b.skeleton.parents)
    np.testing.assert_array_equal(a.skeleton.offsets, b.skeleton.offsets)
    assert a.skeleton.channels == b.skeleton.channels
    assert a.skeleton.end_sites.keys() == b.skeleton.end_sites.keys()
    np.testing.assert_array_equal(a.root_pos, b.root_pos)
    np.testing.assert_array_equal(a.local_rot, b.local_rot)
    assert a.fps == b.fps


def test_archive_round_trip_is_exact(builtin_db, tmp_path):
    path = tmp_path / "builtin.npz"
    save_database(builtin_db, path)
    loaded = load_database_archive(path)
    assert loaded.name == builtin_db.name and loaded.fps == builtin_db.fps
    assert loaded.locomotion.keys() == builtin_db.locomotion.keys()
    for key, loco in builtin_db.locomotion.items():
        _assert_clips_equal(loco.clip, loaded.locomotion[key].clip)
        np.testing.assert_array_equal(loco.contacts.left, loaded.locomotion[key].contacts.left)
        assert loco.speed_mps == loaded.locomotion[key].speed_mps
    for hand in ("left", "right"):
        assert loaded.actions[hand].keys() == builtin_db.actions[hand].keys()
        for action_id, action in builtin_db.actions[hand].items():
            other = loaded.actions[hand][action_id]
            assert (other.kind, other.hand, len(other.examples)) == (action.kind, action.hand, len(action.examples))
            for ex, ex2 in zip(action.examples, other.examples, strict=True):
                assert ex.apex_frame == ex2.apex_frame
                _assert_clips_equal(ex.clip, ex2.clip)
    assert len(loaded.two_handed) == len(builtin_db.two_handed)
    _assert_clips_equal(builtin_db.two_handed[0].both, loaded.two_handed[0].both)
    np.testing.assert_array_equal(builtin_db.partition.left_arm, loaded.partition.left_arm)
    # The archive holds arrays only: nothing in it needs pickle to load.
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            with z.open(name) as f:
                np.lib.format.read_array(f, allow_pickle=False)


def test_archive_errors_are_clear(tmp_path):
    garbage = tmp_path / "bad.npz"
    garbage.write_bytes(b"not an archive")
    with pytest.raises(ManifestError, match="cannot read database archive"):
        load_database_archive(garbage)
    other = tmp_path / "other.npz"
    np.savez(other, header=np.frombuffer(b'{"format": "something-else"}', dtype=np.uint8))
    with pytest.raises(ManifestError, match="not a motionsplice-database"):
        load_database_archive(other)


def test_bake_cli_writes_a_loadable_archive(tmp_path):
    out = tmp_path / "baked.npz"
    done = subprocess.run(
        [sys.executable, "-m", "motionsplice.cli", "bake", str(out)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    db = load_database_archive(out)
    assert {"idle", "walk", "run"} <= db.locomotion.keys()
    assert len(db.actions["left"]["reach"].examples) >= 40
    # the splicer's precomputation is baked beside the database, and a Splicer of this code reuses it
    from motionsplice.data.archive import load_archive
    from motionsplice.method.splicer import PRECOMPUTATION_TYPES, Splicer

    db, extras = load_archive(out, PRECOMPUTATION_TYPES)
    assert Splicer(db, precomputed=extras["splicer"]).reused_precomputation


def test_archive_stores_shared_objects_once_and_arrays_packed(builtin_db, tmp_path):
    """Every clip shares the database's one Skeleton: stored once, shared again on load; the
    arrays live in one buffer per dtype (a member per array made start-up read 4,400 of them)."""
    path = tmp_path / "builtin.npz"
    save_database(builtin_db, path)
    with zipfile.ZipFile(path) as z:
        assert len(z.namelist()) <= 4, z.namelist()
    loaded = load_database_archive(path)
    clips = [loco.clip for loco in loaded.locomotion.values()]
    clips += [ex.clip for per_hand in loaded.actions.values() for a in per_hand.values() for ex in a.examples]
    assert len(clips) > 100 and all(c.skeleton is loaded.skeleton for c in clips)
    # arrays are views of the packed buffers, each its own, not overlapping a neighbour
    first, second = clips[0], clips[1]
    before = second.root_pos.copy()
    first.root_pos[:] = 0.0
    np.testing.assert_array_equal(second.root_pos, before)


def test_archive_of_format_1_still_loads(builtin_db, tmp_path):
    """Format 1 (a member per array, every object written out in full) is read as before."""
    import json

    from motionsplice.data import archive

    class _NoSharing(dict):  # format 1 never referred back to an object
        def __contains__(self, key):
            return False

    arrays: list = []
    tree = archive._encode(builtin_db, arrays, _NoSharing())
    header = json.dumps({"format": "motionsplice-database/1", "database": tree}).encode()
    path = tmp_path / "v1.npz"
    np.savez_compressed(
        path, header=np.frombuffer(header, dtype=np.uint8), **{f"a{i}": a for i, a in enumerate(arrays)}
    )
    loaded = load_database_archive(path)
    assert loaded.locomotion.keys() == builtin_db.locomotion.keys()
    _assert_clips_equal(builtin_db.locomotion["walk"].clip, loaded.locomotion["walk"].clip)
    reach = builtin_db.actions["left"]["reach"].examples[-1].clip
    _assert_clips_equal(reach, loaded.actions["left"]["reach"].examples[-1].clip)


def _splices(splicer):
    """A splice with two reaches inside their hulls, the same at another height, and a re-splice."""
    from motionsplice.core.clip import character_frame, from_character_frame
    from motionsplice.method.request import Character
    from motionsplice.method.splicer import HandTask, SpliceRequest

    plain = splicer.splice(SpliceRequest("walk", 3.0)).clip
    origins, headings = character_frame(plain, splicer.partition)
    tasks = {}
    for hand, contact_s in (("left", 1.2), ("right", 2.2)):
        space = splicer.action_space(hand, "reach", locomotion="walk", other_action="reach")
        f = round(contact_s * plain.fps)
        target = from_character_frame(space.sample_interior(1, 7)[0], origins[f], headings[f])
        tasks[hand] = HandTask("reach", tuple(target), contact_s)
    both = SpliceRequest("walk", 3.0, **tasks)
    first = splicer.splice(both)
    tall = splicer.splice(SpliceRequest("walk", 3.0, character=Character(1.9), right=HandTask("drink")))
    again = splicer.resplice(both, first, 40, "left", np.asarray(tasks["left"].target) + np.array([0.0, 0.05, 0.0]))
    return [first, tall, again]


def test_baked_precomputation_splices_bit_for_bit_and_is_not_recomputed(builtin_db, tmp_path, monkeypatch):
    from motionsplice.data.archive import load_archive
    from motionsplice.method import splicer as splicer_module
    from motionsplice.method.splicer import PAPER_MODES, PRECOMPUTATION_TYPES, Splicer

    computed = Splicer(builtin_db)
    assert not computed.reused_precomputation
    path = tmp_path / "baked.npz"
    save_database(builtin_db, path, extras={"splicer": computed.precomputation()}, extra_types=PRECOMPUTATION_TYPES)
    db, extras = load_archive(path, PRECOMPUTATION_TYPES)
    assert load_archive(path)[1] == {}  # the database alone skips the extras
    stack = extras["splicer"].actions[("left", "reach")].stack
    assert stack.skeleton is db.skeleton  # the extras share the database's objects

    def recomputed(*args, **kwargs):
        raise AssertionError("a reused precomputation was computed again")

    with monkeypatch.context() as patch:
        patch.setattr(splicer_module, "precompute_alignments", recomputed)
        patch.setattr(splicer_module, "fit_trunk_weights", recomputed)
        patch.setattr(Splicer, "_action_model", recomputed)
        reused = Splicer(db, precomputed=extras["splicer"])
        assert reused.reused_precomputation
        for want, got in zip(_splices(computed), _splices(reused), strict=True):
            np.testing.assert_array_equal(got.clip.local_rot, want.clip.local_rot)
            np.testing.assert_array_equal(got.clip.root_pos, want.clip.root_pos)
            assert got.report["hands"].keys() == want.report["hands"].keys()
    # made by other modes, or by other code (its fingerprint differs): computed again, not reused
    assert not Splicer(db, modes=PAPER_MODES, precomputed=extras["splicer"]).reused_precomputation
    with monkeypatch.context() as patch:
        patch.setattr(splicer_module, "_code_digest", lambda: "other code")
        assert not Splicer(db, precomputed=extras["splicer"]).reused_precomputation


def test_a_precomputation_of_another_database_is_not_reused(builtin_db):
    import dataclasses

    from motionsplice.method.splicer import Splicer

    precomputed = Splicer(builtin_db).precomputation()
    other = dataclasses.replace(builtin_db, name="another")  # same clips, another database
    assert not Splicer(other, precomputed=precomputed).reused_precomputation
    assert Splicer(builtin_db, precomputed=precomputed).reused_precomputation


def test_an_extra_that_no_longer_decodes_is_left_out_and_the_database_loads(builtin_db, tmp_path):
    """An archive baked by older code whose types have changed since: its database still loads, the
    extra is dropped (the splicer then computes its precomputation again), no error."""
    import json

    from motionsplice.data.archive import load_archive
    from motionsplice.method.splicer import PRECOMPUTATION_TYPES, Splicer

    path = tmp_path / "baked.npz"
    save_database(builtin_db, path, {"splicer": Splicer(builtin_db).precomputation()}, PRECOMPUTATION_TYPES)
    with np.load(path) as data:
        members = {k: data[k] for k in data.files}
    header = json.loads(members["header"].tobytes())
    models = header["extras"]["splicer"]["fields"]["actions"]["__dict__"]
    del models[0][1]["fields"]["peak_speed_mps"]  # a field the code now requires
    members["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez_compressed(path, **members)
    db, extras = load_archive(path, PRECOMPUTATION_TYPES)
    assert extras == {} and db.locomotion.keys() == builtin_db.locomotion.keys()
    assert not Splicer(db, precomputed=extras.get("splicer")).reused_precomputation


def test_a_field_the_code_no_longer_has_keeps_later_references_right():
    """Objects inside a dropped field still take their numbers: a reference after them resolves to
    the object it named (not its neighbour)."""
    import dataclasses

    from motionsplice.data import archive

    @dataclasses.dataclass
    class Leaf:
        value: int

    @dataclasses.dataclass
    class Pair:
        gone: Leaf
        kept: Leaf

    @dataclasses.dataclass
    class Root:
        pair: Pair
        again: Leaf

    kept = Leaf(2)
    arrays: list = []
    tree = archive._encode(Root(Pair(Leaf(1), kept), kept), arrays, {}, archive._types((Leaf, Pair, Root)))

    @dataclasses.dataclass
    class NewPair:  # the same type after its field `gone` was removed
        kept: Leaf

    types = {**archive._types((Leaf, Root)), "Pair": NewPair}
    root = archive._decode(tree, arrays, [], types)
    assert root.again is root.pair.kept and root.again.value == 2
