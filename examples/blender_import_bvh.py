"""Import a BVH written by motionsplice into Blender with Blender's own importer, at 60 fps.

    blender --python examples/blender_import_bvh.py -- out.bvh [--units m|cm]
    blender -b --python examples/blender_import_bvh.py -- out.bvh --units cm --save out.blend

`--units` is what `motionsplice splice --units` wrote (default m): the import scale is 1.0 for
metres and 0.01 for centimetres, so in Blender (metres) the character has its own height either
way. The scene takes the file's 60 fps (`update_scene_fps`; Blender's default is 24, which would
play the motion 2.5 times too slowly) and exactly the file's frames.

Debian's Blender 3.4 importer opens files with mode 'rU', which Python 3.11 refuses
(`ValueError: invalid mode: 'rU'`); this script fixes that in the running Blender, without
touching Blender's files. Copied into Blender's startup folder
(~/.config/blender/3.4/scripts/startup/), it fixes File > Import > Motion Capture (.bvh) too.
See docs/bvh.md ("Blender").
"""

from __future__ import annotations

import argparse
import builtins
import sys

import bpy

UNIT_SCALE = {"m": 1.0, "cm": 0.01}  # Blender units (metres) per file unit


def patch_bvh_importer() -> None:
    """Make the BVH importer's open() drop the 'U' mode flag that Python 3.11 removed."""
    from io_anim_bvh import import_bvh

    def open_without_u(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    # A module global shadows the builtin for that module only; harmless where 'rU' is gone.
    import_bvh.open = open_without_u


def import_bvh(path: str, units: str = "m") -> bpy.types.Object:
    """Import `path` with Blender's importer into the current scene; the new armature object."""
    patch_bvh_importer()
    before = set(bpy.context.scene.objects)
    result = bpy.ops.import_anim.bvh(filepath=path, global_scale=UNIT_SCALE[units], update_scene_fps=True)
    if result != {"FINISHED"}:
        raise RuntimeError(f"BVH import of {path} failed: {result}")
    armature = next(ob for ob in bpy.context.scene.objects if ob not in before and ob.type == "ARMATURE")
    # the file's frames exactly (the importer's update_scene_duration only ever lengthens the scene)
    first, last = armature.animation_data.action.frame_range
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = int(first), int(last)
    return armature


@bpy.app.handlers.persistent
def _patch_after_load(*_args) -> None:
    patch_bvh_importer()


def register() -> None:
    """As a startup script: fix the importer behind File > Import."""
    # Startup scripts run before the add-ons can be imported; a file load (the startup file's
    # too) comes after them.
    if _patch_after_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_patch_after_load)


def unregister() -> None:
    if _patch_after_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_patch_after_load)


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(
        prog="blender --python blender_import_bvh.py --", description=__doc__.splitlines()[0]
    )
    parser.add_argument("bvh", help="a BVH file written by motionsplice")
    parser.add_argument("--units", choices=sorted(UNIT_SCALE), default="m", help="what `splice --units` wrote")
    parser.add_argument("--save", default=None, metavar="FILE.blend", help="save the scene there")
    args = parser.parse_args(argv)
    armature = import_bvh(args.bvh, args.units)
    scene = bpy.context.scene
    print(
        f"imported {armature.name}: {len(armature.pose.bones)} bones, "
        f"frames {scene.frame_start}-{scene.frame_end} at {scene.render.fps} fps"
    )
    if args.save:
        bpy.ops.wm.save_as_mainfile(filepath=args.save)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
