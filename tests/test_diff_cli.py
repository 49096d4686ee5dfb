"""``mocapfit diff``: exit codes, JSON, the worst joint, BVH vs USD, fitted vs unfitted."""

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from mocapfit import quat
from mocapfit.cli.main import cli
from mocapfit.formats import load_motion, save_motion

WALK = "cmu_02_01_walk_mb_bartekk.bvh"


def run(*args):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    return r.exit_code, r.stdout


def test_same_file_exit_0_json(fixture_path):
    code, out = run("diff", fixture_path(WALK), fixture_path(WALK), "--json")
    assert code == 0
    d = json.loads(out)
    assert d["within_tolerance"] is True and d["max_diff"] == 0 and d["first_differing_frame"] is None
    assert d["frames"] == [344, 344] and d["fps"] == [120.0, 120.0]
    assert len(d["joints"]) == 38 and d["mocapfit_version"]


def test_edited_clip_exit_1_names_worst_joint(fixture_path, tmp_path):
    m = load_motion(fixture_path(WALK))
    j = m.skeleton.index("RightForeArm")
    r = m.rotations.copy()
    r[150:160, j] = quat.mul(r[150:160, j], quat.exp(np.array([0.0, 0.3, 0.0])))
    edited = tmp_path / "edited.bvh"
    save_motion(m.replace(rotations=r), edited)
    code, out = run("diff", fixture_path(WALK), edited, "--json")
    assert code == 1
    d = json.loads(out)
    # Independent: the worst point is the one whose world position moved most.
    pa = m.world_positions(include_end_sites=True)
    pb = load_motion(edited).world_positions(include_end_sites=True)
    dist = np.linalg.norm(pa - pb, axis=-1)
    names = [p["joint"] for p in d["joints"]]
    assert d["worst_joint"] == names[int(np.argmax(dist.max(axis=0)))]
    assert d["worst_joint"] in ("RightHand", "RightFingerBase", "RightHandIndex1", "RThumb",
                                "RightHandIndex1_End", "RThumb_End")
    assert d["max_diff"] == pytest.approx(dist.max(), abs=1e-9)
    assert d["first_differing_frame"] == 150
    assert d["within_tolerance"] is False
    # Text output names it too; a loose tolerance (in % of body height) passes.
    code, text = run("diff", fixture_path(WALK), edited)
    assert code == 1 and f"at joint {d['worst_joint']}, frame" in text and "NOT within" in text
    code, _ = run("diff", fixture_path(WALK), edited, "--tolerance", f"{d['max_diff_pct_height'] * 1.01}%")
    assert code == 0


def test_frame_count_and_bad_input(fixture_path, tmp_path):
    m = load_motion(fixture_path(WALK))
    short = tmp_path / "short.bvh"
    save_motion(m[:300], short)
    code, out = run("diff", fixture_path(WALK), short, "--json")
    d = json.loads(out)
    assert code == 1 and d["frame_count_differs"] and d["first_differing_frame"] == 300 and d["max_diff"] < 1e-5
    code, _ = run("diff", fixture_path(WALK), short, "--ignore-frame-count")
    assert code == 0
    # Bad input: one line on stderr, exit 2 as diff(1) does, so that "differs" (1) and
    # "could not compare" are told apart (through the real entry point).
    p = subprocess.run([sys.executable, "-m", "mocapfit", "diff", str(fixture_path(WALK)), str(tmp_path / "nope.bvh")],
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "nope.bvh" in p.stderr
    code, _ = run("diff", fixture_path(WALK), short, "--tolerance", "lots")
    assert code == 2


@pytest.mark.skipif(importlib.util.find_spec("mocapfit.formats.usd") is None, reason="formats/usd/__init__.py not there yet")
def test_bvh_and_its_usd_conversion_exit_0(fixture_path, tmp_path):
    usd = tmp_path / "walk.usda"
    code, _ = run("convert", fixture_path(WALK), usd, "--units", "cmu")
    assert code == 0
    code, out = run("diff", fixture_path(WALK), usd, "--json")
    d = json.loads(out)
    assert code == 0, d["summary"]
    assert d["max_diff"] < 1e-4 and d["frames"] == [344, 344]


@pytest.mark.skipif(importlib.util.find_spec("mocapfit.fitting.fitter") is None, reason="mocapfit/fitting/fitter.py not there yet")
def test_fitted_vs_unfitted_exit_1_names_the_constrained_joint(fixture_path, tmp_path):
    # A hand moved by 6 % of body height at one frame. The fit spreads that over the arm
    # (and a little over the body) through smooth displacement splines, so the right hand
    # chain is what differs most, and a point of it is the worst one named.
    from mocapfit.body.analysis import body_height
    from mocapfit.cli.fit import run_fit

    m = load_motion(fixture_path(WALK))
    h = body_height(m)
    cons = tmp_path / "c.json"
    cons.write_text(json.dumps({"constraints": [{"joint": "RightHand", "frame": 200, "offset": [0.06 * h, 0, 0]}]}))
    out = tmp_path / "fitted.bvh"
    run_fit(str(fixture_path(WALK)), str(cons), outputs=[str(out)], quiet=True)
    code, text = run("diff", fixture_path(WALK), out, "--json")
    d = json.loads(text)
    assert code == 1 and d["within_tolerance"] is False
    # Independently: FK of both files, distance per point and frame.
    fitted = load_motion(out)
    dist = np.linalg.norm(fitted.world_positions(include_end_sites=True) - m.world_positions(include_end_sites=True),
                          axis=-1)
    hand = m.skeleton.index("RightHand")
    assert np.linalg.norm(fitted.world_positions()[200, hand] - m.world_positions()[200, hand]) == \
        pytest.approx(0.06 * h, rel=1e-3)  # the fit did move the hand by the offset
    names = [p["joint"] for p in d["joints"]]
    assert d["worst_joint"] == names[int(np.argmax(dist.max(axis=0)))]
    assert d["worst_joint"] in ("RightHand", "RightFingerBase", "RightHandIndex1", "RThumb",
                                "RightHandIndex1_End", "RThumb_End")
    assert d["max_diff"] == pytest.approx(dist.max(), abs=1e-6)
    per = {j["joint"]: j for j in d["joints"]}
    assert per["RightHand"]["max"] == pytest.approx(dist[:, hand].max(), abs=1e-6)
    assert per["RightHand"]["frame"] == int(np.argmax(dist[:, hand]))
    assert per["RightHand"]["max"] >= 0.06 * h * (1 - 1e-3)
    # The far foot barely moves: under a tenth of the hand's change.
    assert per["LeftFoot"]["max"] < 0.1 * per["RightHand"]["max"]
    assert per["LeftFoot"]["max"] == pytest.approx(dist[:, m.skeleton.index("LeftFoot")].max(), abs=1e-6)
