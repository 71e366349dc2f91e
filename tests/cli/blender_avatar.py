# Run by Blender: blender --background --factory-startup --python blender_avatar.py -- OUT.json BVH VRMA FPS
# Imports our avatar BVH (Blender's BVH importer) and our VRM Animation (as
# glTF, Blender's glTF importer) and writes every joint's world position at
# every frame, back in glTF/BVH axes (Y up), to OUT.json.
import builtins
import json
import os
import shutil
import sys
import tempfile

import bpy

# Debian's Blender 3.4 BVH importer opens the file with mode 'rU', which
# Python 3.11 removed; patch open() here instead of touching the output.
_open = builtins.open


def _open_no_u(file, mode="r", *args, **kwargs):
    if isinstance(mode, str) and "U" in mode:
        mode = mode.replace("U", "") or "r"
    return _open(file, mode, *args, **kwargs)


builtins.open = _open_no_u

argv = sys.argv[sys.argv.index("--") + 1:]
out_path, bvh_path, vrma_path, fps = argv


def yup(v):  # Blender Z-up (x, y, z) -> glTF / BVH Y-up (x, z, -y)
    return [v[0], v[2], -v[1]]


def clear():
    bpy.ops.wm.read_factory_settings(use_empty=True)


result = {}

# --- BVH ---------------------------------------------------------------
clear()
bpy.ops.import_anim.bvh(filepath=bvh_path, global_scale=1.0, frame_start=1,
                        use_fps_scale=False, update_scene_fps=True,
                        update_scene_duration=True, rotate_mode="NATIVE",
                        axis_forward="-Z", axis_up="Y")
arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
scene = bpy.context.scene
first, last = (int(round(x)) for x in arm.animation_data.action.frame_range)
frames = []
for f in range(first, last + 1):
    scene.frame_set(f)
    frames.append({pb.name: yup(arm.matrix_world @ pb.head) for pb in arm.pose.bones})
result["bvh"] = frames

# --- VRMA as glTF ------------------------------------------------------
clear()
tmp = tempfile.mkdtemp()
glb = os.path.join(tmp, "anim.glb")  # the importer wants a glTF extension
shutil.copyfile(vrma_path, glb)
# the importer puts a key at time t on frame t * (scene fps): at the take's
# own rate every key is on a whole frame
bpy.context.scene.render.fps = int(fps)
bpy.context.scene.render.fps_base = 1.0
bpy.ops.import_scene.gltf(filepath=glb)
objs = {o.name: o for o in bpy.context.scene.objects}
keys = set()
for o in objs.values():
    ad = o.animation_data
    if ad and ad.action:
        for fc in ad.action.fcurves:
            for k in fc.keyframe_points:
                keys.add(round(k.co[0], 3))
keys = sorted(keys)
scene = bpy.context.scene
frames = []
for k in keys:
    scene.frame_set(int(k), subframe=k - int(k))
    frames.append({n: yup(o.matrix_world.translation) for n, o in objs.items()})
result["vrma"] = frames
result["vrma_fps"] = scene.render.fps / scene.render.fps_base
shutil.rmtree(tmp)

with _open(out_path, "w") as f:
    json.dump(result, f)
