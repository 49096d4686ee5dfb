"""Blender's own BVH importer reads what we write (skips where blender is absent)."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit.body import analysis
from mocapfit.formats.bvh import read_bvh, write_bvh

# Runs inside Blender: import each BVH with no axis conversion, sample pose-bone heads.
BLENDER_SCRIPT = r"""
import builtins, json, sys
import bpy
_open = builtins.open
def _open_without_U(file, mode="r", *args, **kwargs):
    # Blender 3.4's BVH add-on opens with mode "rU", which Python 3.11 rejects.
    return _open(file, mode.replace("U", ""), *args, **kwargs)
builtins.open = _open_without_U
jobs = json.loads(sys.argv[sys.argv.index("--") + 1])
out = {}
for job in jobs:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=job["path"], axis_forward="Y", axis_up="Z", global_scale=1.0,
                            frame_start=1, use_fps_scale=False, rotate_mode="NATIVE")
    arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
    frames = {}
    for f in job["frames"]:
        bpy.context.scene.frame_set(1 + f)
        frames[f] = {pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones}
    out[job["path"]] = frames
with _open(jobs[0]["result"], "w") as fh:
    json.dump(out, fh)
"""

NAMES = ["cmu_02_01_walk_mb_bartekk.bvh", "eyesjapan_sample_6ch_all_joints.bvh", "cmu_131_01_startwalkstop_max.bvh"]


@pytest.mark.skipif(shutil.which("blender") is None, reason="blender is not on PATH")
def test_blender_reads_our_bvh_with_same_joint_positions(tmp_path):
    motions, jobs = {}, []
    result = tmp_path / "blender.json"
    for name in NAMES:
        m = read_bvh(FIXTURES / name)[:150]  # a slice keeps Blender's keyframing quick
        path = tmp_path / name
        write_bvh(m, path)
        motions[str(path)] = read_bvh(path)
        jobs.append({"path": str(path), "frames": [0, 37, 74, 149], "result": str(result)})
    r = subprocess.run(["blender", "-b", "--factory-startup", "--python-expr", BLENDER_SCRIPT, "--", json.dumps(jobs)],
                       capture_output=True, text=True, timeout=600)
    assert result.exists(), r.stdout[-2000:] + r.stderr[-2000:]
    got = json.loads(result.read_text())
    for path, m in motions.items():
        ours = m.world_positions()
        h = analysis.body_height(m)
        worst = 0.0
        for f, heads in got[path].items():
            for j, name in enumerate(m.skeleton.names):
                worst = max(worst, np.abs(np.array(heads[name]) - ours[int(f), j]).max())
        assert worst <= 1e-4 * h, (path, worst, h)
