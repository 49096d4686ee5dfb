"""Rendering: pictures are checked by their pixels, through the camera's own projection."""

import json
import subprocess
import sys
import types
from fractions import Fraction

import numpy as np
import pytest

from mocapfit import quat
from mocapfit.errors import MissingExtraError, MocapfitError
from mocapfit.formats import load_motion

pv = pytest.importorskip("pyvista")
iio = pytest.importorskip("imageio.v3")

from conftest import FIXTURES, ROOT, corpus_files, need_corpus  # noqa: E402

from mocapfit.render import animation, plot_curves, plot_levels, strip_frames, thumbnail  # noqa: E402
from mocapfit.render import scene as sc  # noqa: E402
from mocapfit.render._backend import world_to_pixel  # noqa: E402

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
POSE = 150  # mid-stride: feet apart, arms swinging


@pytest.fixture(scope="module")
def walk():
    return load_motion(WALK)


def rgb255(c):
    return np.array(c) * 255.0


def is_colour(pixels, rgb, tol=0.12):
    """Pixels whose chromaticity (colour with brightness divided out) is that of rgb:
    shading changes brightness, not hue, so a lit or shadowed tube still counts."""
    p = np.asarray(pixels, dtype=float)
    s = p.sum(axis=-1, keepdims=True)
    chroma = p / np.maximum(s, 1.0)
    ref = np.asarray(rgb, dtype=float) / sum(rgb)
    return (np.abs(chroma - ref).max(axis=-1) < tol) & (s[..., 0] > 60)


def is_neutral(pixels):
    p = np.asarray(pixels, dtype=float)
    return (p.max(axis=-1) - p.min(axis=-1)) < 12


def side_camera(stage, motion, f, distance=3.0):
    """A fixed camera, chosen here rather than by the renderer: looking at the pose
    from the side, perpendicular to the walk's travel, slightly from above."""
    pos = motion.world_positions(include_end_sites=True)[f]
    H = stage.framing.height
    centre = pos.mean(axis=0)
    travel = motion.root_positions[-1] - motion.root_positions[0]
    travel[1] = 0
    side = np.cross([0.0, 1.0, 0.0], travel / np.linalg.norm(travel))
    eye = centre + distance * H * side + np.array([0.0, 0.3 * H, 0.0])
    stage.set_camera(eye, centre, (0.0, 1.0, 0.0))
    return pos


def vtk_pixels(renderer, points):
    """Image (row, col) of world points via vtkCoordinate (independent of the
    renderer module's helper)."""
    from vtkmodules.vtkRenderingCore import vtkCoordinate

    h = renderer.GetRenderWindow().GetSize()[1]
    out = []
    for p in points:
        c = vtkCoordinate()
        c.SetCoordinateSystemToWorld()
        c.SetValue(*map(float, p))
        x, y = c.GetComputedDoubleDisplayValue(renderer)
        out.append((int(round(h - 1 - y)), int(round(x))))
    return np.array(out)


def majority(img, rc, test, r=1):
    """Whether most pixels of the (2r+1)^2 block at rc pass ``test``."""
    row, col = rc
    block = img[max(row - r, 0):row + r + 1, max(col - r, 0):col + r + 1].reshape(-1, 3)
    return test(block).mean() > 0.5


# -- pixels of a known pose -----------------------------------------------------------
def test_head_and_feet_fall_on_skeleton_pixels_and_the_rest_is_background(walk):
    sk = walk.skeleton
    with sc.Stage([walk], (480, 360), trajectories=False, frame_labels=False) as stage:
        stage.show(POSE, aim=False)
        pos = side_camera(stage, walk, POSE)
        img = stage.snapshot()
        assert img.shape == (360, 480, 3)
        names = ["Head", "LeftFoot", "RightFoot"]
        rc = vtk_pixels(stage.renderer, pos[[sk.index(n) for n in names]])
        # The module's own projection agrees with vtkCoordinate to a pixel.
        mine = world_to_pixel(stage.renderer, pos[[sk.index(n) for n in names]])
        np.testing.assert_allclose(mine[:, ::-1], rc, atol=1.0)
        blue = sc.colour(0)
        for name, p in zip(names, rc):
            assert 0 <= p[0] < 360 and 0 <= p[1] < 480, name
            assert majority(img, p, lambda b: is_colour(b, blue)), f"{name} at {p} is {img[p[0], p[1]]}"
        # Head above both feet on screen: the up axis points up.
        assert rc[0, 0] < rc[1, 0] - 100 and rc[0, 0] < rc[2, 0] - 100
        all_rc = vtk_pixels(stage.renderer, pos)
        skel = is_colour(img, blue)
        # Skeleton pixels cover the projected points' box (plus the sphere radius), and no more.
        rows, cols = np.nonzero(skel)
        assert skel.sum() > 2000
        assert rows.min() >= all_rc[:, 0].min() - 12 and rows.max() <= all_rc[:, 0].max() + 12
        assert cols.min() >= all_rc[:, 1].min() - 12 and cols.max() <= all_rc[:, 1].max() + 12
        # Everywhere far from the body: background or grey ground, never a colour.
        far = np.ones(skel.shape, bool)
        far[max(all_rc[:, 0].min() - 15, 0):all_rc[:, 0].max() + 15,
            max(all_rc[:, 1].min() - 15, 0):all_rc[:, 1].max() + 15] = False
        assert far.sum() > 0.5 * far.size
        assert is_neutral(img[far]).all()
        # The top rows (sky) are exactly the background colour.
        np.testing.assert_allclose(img[:5].reshape(-1, 3), np.tile(rgb255(sc.BACKGROUND), (5 * 480, 1)), atol=2)


def test_up_axis_honoured_for_a_z_up_motion(walk):
    # The same walk turned +90 degrees about X: Y-up becomes Z-up.
    r = quat.exp(np.array([np.pi / 2, 0.0, 0.0]))
    t = walk.translations.copy()
    q = walk.rotations.copy()
    t[:, 0] = quat.rotate(r, t[:, 0])
    q[:, 0] = quat.mul(r, q[:, 0])
    zup = walk.replace(translations=t, rotations=q, up_axis="Z", euler_hint=None)
    pos = zup.world_positions(include_end_sites=True)[POSE]
    ref = walk.world_positions(include_end_sites=True)[POSE]
    np.testing.assert_allclose(pos[:, 2], ref[:, 1], atol=1e-9)  # the construction did what it says
    sk = zup.skeleton
    with sc.Stage([zup], (320, 320), trajectories=False, frame_labels=False) as stage:
        assert stage.framing.up == 2
        stage.show(POSE)  # the renderer's own follow camera
        img = stage.snapshot()
        head, lf, rf = vtk_pixels(stage.renderer, pos[[sk.index(n) for n in ("Head", "LeftFoot", "RightFoot")]])
        for p in (head, lf, rf):
            assert majority(img, p, lambda b: is_colour(b, sc.colour(0)))
        assert head[0] < min(lf[0], rf[0]) - 80  # head drawn above the feet


def test_overlay_shows_both_colours_at_their_heads(walk, tmp_path):
    run = load_motion(RUN)
    with sc.Stage([walk, run], (480, 360), trajectories=False, frame_labels=False) as stage:
        f = 60
        stage.show(f)
        img = stage.snapshot()
        for i, m in enumerate((walk, run)):
            head = m.world_positions(include_end_sites=True)[f, m.skeleton.index("Head")]
            (p,) = vtk_pixels(stage.renderer, [head])
            assert majority(img, p, lambda b: is_colour(b, sc.colour(i))), f"clip {i} head at {p}"
        assert is_colour(img, sc.colour(0)).sum() > 500 and is_colour(img, sc.colour(1)).sum() > 500
    out = tmp_path / "overlay.png"
    summary = thumbnail([walk[:run.num_frames], run], out, labels=["walk", "run"], frames=4, size=(640, 300))
    png = iio.imread(out)
    assert png.shape[:2] == (300, 640) and summary["frames"] == [0, 58, 115, 173]
    # Each of the 4 panels shows both clips.
    for k in range(4):
        panel = png[:, k * 160 + 2:(k + 1) * 160 - 2, :3]
        assert is_colour(panel, sc.colour(0)).sum() > 100, k
        assert is_colour(panel, sc.colour(1)).sum() > 100, k


# -- filmstrips ---------------------------------------------------------------------
def test_strip_frames():
    assert strip_frames(344, 8).tolist() == [0, 49, 98, 147, 196, 245, 294, 343]
    assert strip_frames(3, 8).tolist() == [0, 1, 2]
    # One second (120 frames) centred on frame 200.
    assert strip_frames(344, 5, around=200, fps=120).tolist() == [140, 170, 200, 230, 260]
    # Near the end the window slides inside the clip.
    assert strip_frames(344, 5, around=340, fps=120).tolist() == [223, 253, 283, 313, 343]
    # A transition 100..140 (end exclusive): its span again, half on each side.
    assert strip_frames(344, 1, around=200).tolist() == [200]
    assert strip_frames(344, 1, highlight=(100, 141)).tolist() == [120]
    fr = strip_frames(344, 9, highlight=(100, 140))
    assert fr[0] == 80 and fr[-1] == 160 and len(fr) == 9


def test_filmstrip_panels_highlight_and_contacts(walk, tmp_path):
    out = tmp_path / "strip.png"
    f_contact = 170
    sk = walk.skeleton
    pos = walk.world_positions(include_end_sites=True)
    lf = sk.index("LeftFoot")
    plant = types.SimpleNamespace(point=lf, start=f_contact - 5, end=f_contact + 5, position=pos[f_contact, lf])
    summary = thumbnail(walk, out, frames=6, around=170, highlight=(150, 180), contacts=[plant], size=(960, 360))
    img = iio.imread(out)[..., :3]
    assert img.shape == (360, 960, 3)
    frames = summary["frames"]
    assert len(frames) == 6 and frames[0] <= 150 and frames[-1] >= 179
    # Panel separators every 160 px, background tinted exactly on the transition's panels.
    for k, f in enumerate(frames):
        top = img[3, k * 160 + 80]
        want = sc.HIGHLIGHT_BACKGROUND if 150 <= f < 180 else sc.BACKGROUND
        np.testing.assert_allclose(top, rgb255(want), atol=2, err_msg=f"panel {k} frame {f}")
        if k:
            assert is_neutral(img[:, k * 160 - 1]).all() and img[100, k * 160 - 1].max() < 160
    # The plant's disc, seen with a fixed camera: dark on the ground where it holds,
    # light grey before it starts.
    with sc.Stage([walk], (400, 300), contacts=[plant], trajectories=False, frame_labels=False) as stage:
        ground = pos[f_contact, lf].copy()
        ground[1] = stage.framing.ground
        H = stage.framing.height
        # From above: the foot covers the disc's middle, so look at a ring inside its rim.
        eye = ground + np.array([0.0, 2.0 * H, 0.0]) + 0.4 * H * np.array([0.3, 0.0, 1.0])
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        ring = ground + 0.8 * sc.CONTACT_RADIUS * H * np.stack([np.cos(ang), np.zeros(24), np.sin(ang)], axis=1)
        for f, want in ((f_contact, sc.CONTACT_ACTIVE), (f_contact - 20, sc.CONTACT_IDLE)):
            stage.show(f, aim=False)
            stage.set_camera(eye, ground, (0.0, 0.0, -1.0))
            img = stage.snapshot()
            rc = vtk_pixels(stage.renderer, ring)
            hits = [np.abs(img[r, c].astype(float) - rgb255(want)).max() <= 3 for r, c in rc]
            assert np.mean(hits) >= 0.6, (f, np.mean(hits))


def test_filmstrip_of_a_long_clip_is_quick_and_has_every_panel(tmp_path):
    need_corpus()
    (path,) = [p for p in corpus_files("bvh", "cmu_01_01_jumps*.bvh")][:1] or [None]
    if path is None:
        pytest.skip("the CMU jumps clip is not in the corpus")
    m = load_motion(path)
    assert m.num_frames == 2752
    summary = thumbnail(m, tmp_path / "jumps.png")
    img = iio.imread(tmp_path / "jumps.png")[..., :3]
    assert summary["frames"][0] == 0 and summary["frames"][-1] == 2751 and len(summary["frames"]) == 8
    for k in range(8):  # a skeleton in every panel
        assert is_colour(img[:, k * 160 + 2:(k + 1) * 160 - 2], sc.colour(0)).sum() > 300, k


# -- animations ---------------------------------------------------------------------
def test_gif_has_the_right_number_of_distinct_frames(walk, tmp_path):
    clip = walk[100:160]  # 60 frames at 120 fps = 0.49 s
    out = tmp_path / "walk.gif"
    summary = animation(clip, out, fps=24, size=(200, 160))
    # Output frame k shows source frame round(k * 120 / 24) = 5k, k = 0..11.
    assert summary["frames"] == 12 and summary["source_frames"] == [0, 55]
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (12, 160, 200)
    rgb = frames[..., :3].astype(int)
    diffs = [np.abs(rgb[k + 1] - rgb[k]).sum() for k in range(11)]
    assert min(diffs) > 0  # every frame differs from the one before
    for k in range(12):
        assert is_colour(rgb[k], sc.colour(0)).sum() > 50
    meta = iio.immeta(out, index=0)
    assert meta.get("duration") in (40, 41, 42)  # 1/24 s, in GIF's 10 ms steps


def test_mp4_needs_imageio_ffmpeg(walk, tmp_path):
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        with pytest.raises(MocapfitError, match="pip install imageio-ffmpeg"):
            animation(walk[:10], tmp_path / "x.mp4")
    else:
        s = animation(walk[:40], tmp_path / "x.mp4", fps=30, size=(160, 120))
        assert s["frames"] == 10 and (tmp_path / "x.mp4").stat().st_size > 0


# -- plots ---------------------------------------------------------------------------
def test_plot_levels(tmp_path):
    report = {"levels": [{"level": i + 1, "frames_per_knot": 60 / 2 ** i, "samples": 30, "max_error": 3.0 / 4 ** i,
                          "mean_error": 1.0 / 4 ** i, "max_error_pct_height": 0.1, "seconds": 0.01}
                         for i in range(5)],
              "tolerance": 0.004, "units": "cm"}
    s = plot_levels(report, tmp_path / "levels.png")
    assert s == {"path": str(tmp_path / "levels.png"), "levels": 5, "log_scale": True}
    img = iio.imread(tmp_path / "levels.png")[..., :3]
    assert img.shape == (450, 800, 3)
    assert is_colour(img, sc.colour(0)).sum() > 300 and is_colour(img, sc.colour(1)).sum() > 300
    with pytest.raises(MocapfitError, match="levels"):
        plot_levels({"nope": 1}, tmp_path / "bad.png")


def test_plot_curves_with_a_highlighted_transition(tmp_path):
    x = np.arange(200)
    s = plot_curves({"output": np.sin(x / 20) + 1, "crossfade": np.cos(x / 20) + 1.5}, tmp_path / "c.png",
                    title="foot sliding", ylabel="cm/frame", highlight=(80, 120))
    assert s["curves"] == pytest.approx({"output": 2.0, "crossfade": 2.5}, abs=1e-3)
    img = iio.imread(tmp_path / "c.png")[..., :3]
    hl = (np.abs(img.astype(int) - rgb255(sc.HIGHLIGHT_BACKGROUND)).max(axis=-1) <= 3).sum()
    assert hl > 2000  # the shaded transition band
    assert is_colour(img, sc.colour(0)).sum() > 200 and is_colour(img, sc.colour(1)).sum() > 200


# -- CLI, errors and laziness --------------------------------------------------------
def test_cli_render_png_and_errors(tmp_path):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    out = tmp_path / "w.png"
    r = CliRunner().invoke(cli, ["render", str(WALK), "-o", str(out), "--frames", "3", "--size", "480x200", "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["frames"] == [0, 172, 343] and summary["size"] == [480, 200]
    assert iio.imread(out).shape[:2] == (200, 480)
    r = CliRunner().invoke(cli, ["render", str(WALK), "-o", str(tmp_path / "w.txt")])
    assert r.exit_code == 1 and "must end in .png" in r.output
    r = CliRunner().invoke(cli, ["render", str(WALK), "-o", str(out), "--around", "999"])
    assert r.exit_code == 1 and "outside the motion" in r.output
    r = CliRunner().invoke(cli, ["render", str(WALK), "-o", str(out), "--size", "big"])
    assert r.exit_code == 2
    # The plain function, as batch calls it: one path, JSON-ish lists.
    from mocapfit.cli.render import run_render

    s = run_render(str(WALK), tmp_path / "b.png", frames=2, size=[200, 100], highlight=[10, 20])
    assert s["inputs"] == [str(WALK)] and s["frames"] == [4, 24] and s["size"] == [200, 100]


def test_bad_requests_are_clear_errors(walk, tmp_path):
    with pytest.raises(MocapfitError, match="highlight"):
        thumbnail(walk, tmp_path / "x.png", highlight=(10, 5))
    with pytest.raises(MocapfitError, match="gif or .mp4"):
        animation(walk, tmp_path / "x.avi")
    with pytest.raises(MocapfitError, match="output folder does not exist"):
        thumbnail(walk[:5], tmp_path / "missing" / "x.png", frames=1, size=(64, 64))
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_core_never_imports_render_and_pyvista_loads_lazily():
    code = ("import sys, mocapfit, mocapfit.fk, mocapfit.body.analysis, mocapfit.fitting.metrics, mocapfit.formats;"
            "assert not any(m.startswith('mocapfit.render') for m in sys.modules), 'core imported render';"
            "from mocapfit.render import thumbnail, animation, plot_levels, plot_curves;"
            "import mocapfit.cli.render;"
            "assert 'pyvista' not in sys.modules and 'vtk' not in sys.modules, 'pyvista imported eagerly'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_missing_pyvista_names_the_extra(monkeypatch, walk, tmp_path):
    from mocapfit.render import _backend

    monkeypatch.setattr(_backend, "_PV", None)
    monkeypatch.setitem(sys.modules, "pyvista", None)  # makes "import pyvista" fail
    with pytest.raises(MissingExtraError, match=r"pip install -e '\.\[render\]'"):
        thumbnail(walk[:3], tmp_path / "x.png", frames=1)


def test_synthetic_two_joint_motion_renders(tmp_path):
    # A tiny skeleton with no End Sites and no names the renderer knows.
    from mocapfit import Motion, Skeleton

    sk = Skeleton(["root", "tip"], [-1, 0], [[0, 0, 0], [0, 1.0, 0]])
    F = 10
    t = np.zeros((F, 2, 3))
    t[:, 0, 0] = np.linspace(0, 1, F)
    t[:, 1] = [0, 1.0, 0]
    m = Motion(sk, t, quat.identity((F, 2)), Fraction(1, 30))
    s = thumbnail(m, tmp_path / "s.png", frames=3, size=(300, 200))
    assert s["frames"] == [0, 4, 9]
    assert is_colour(iio.imread(tmp_path / "s.png")[..., :3], sc.colour(0)).sum() > 50


def test_convert_writes_a_thumbnail_and_checks_its_name_first(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli
    from mocapfit.render import pictures

    legends = []
    draw = pictures._draw_labels
    monkeypatch.setattr(pictures, "_draw_labels", lambda image, labels: (legends.append(list(labels)),
                                                                          draw(image, labels))[1])
    out, thumb = tmp_path / "run.bvh", tmp_path / "run.png"
    r = CliRunner().invoke(cli, ["convert", str(RUN), str(out.resolve()), "--thumbnail", str(thumb)])
    assert r.exit_code == 0, r.output
    assert legends == [["run.bvh"]]  # the output's file name, not its absolute path
    img = iio.imread(thumb)[..., :3]
    assert img.shape == (480, 1280, 3) and is_colour(img, sc.colour(0)).sum() > 2000
    # A wrong thumbnail name is a usage error before anything is written.
    out2 = tmp_path / "run2.bvh"
    r = CliRunner().invoke(cli, ["convert", str(RUN), str(out2), "--thumbnail", str(tmp_path / "run.gif")])
    assert r.exit_code == 2 and not out2.exists()


def test_one_plotter_serves_every_panel_and_every_gif_frame(walk, tmp_path, monkeypatch):
    from mocapfit.render import _backend

    made = []
    real = _backend.new_plotter

    def counting(*a, **k):
        made.append(a)
        return real(*a, **k)

    monkeypatch.setattr(sc, "new_plotter", counting)
    thumbnail(walk, tmp_path / "s.png", frames=8, size=(640, 200))
    assert len(made) == 1
    animation(walk[:60], tmp_path / "a.gif", fps=30, size=(120, 90))
    assert len(made) == 2


def test_fit_thumbnail_overlays_source_and_fitted_around_the_constraints(tmp_path):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    out, thumb, rep = tmp_path / "fit.bvh", tmp_path / "fit.png", tmp_path / "fit.json"
    r = CliRunner().invoke(cli, ["fit", str(WALK), "-c", str(FIXTURES / "fit_walk_constraints.json"), "-o", str(out),
                                 "--report", str(rep), "--thumbnail", str(thumb)])
    assert r.exit_code == 0, r.output
    summary = json.loads(rep.read_text())["thumbnail"]
    # Centred on the constrained frames 20..60, tinted there.
    assert summary["frames"][0] <= 20 and summary["frames"][-1] >= 60
    img = iio.imread(thumb)[..., :3]
    assert is_colour(img, sc.colour(0)).sum() > 2000 and is_colour(img, sc.colour(1)).sum() > 2000


# -- helper roots -------------------------------------------------------------------
@pytest.mark.parametrize("layout", ["static_root", "root_motion_bone"])
def test_helper_roots_are_never_drawn(walk, layout):
    """A static root bone at the origin (joint_Root -> Hips) or a root-motion bone on
    the ground is no part of the body: the skeleton mesh holds no bone from it and no
    point near it, while every bone of the body is drawn as on the plain walk."""
    import relayout

    moved = relayout.static_root(walk, away=400.0) if layout == "static_root" else relayout.root_motion_bone(walk)
    stage = sc.Stage([moved], (160, 120), trajectories=False, frame_labels=False)
    plain = sc.Stage([walk], (160, 120), trajectories=False, frame_labels=False)
    try:
        stage.show(POSE)
        plain.show(POSE)
        surf = stage.surfaces[0]
        body_bones = {(int(p) + 1, int(c) + 1) for p, c in sc.bone_pairs(walk.skeleton)}
        assert {tuple(map(int, b)) for b in surf.bones} == body_bones  # (joint 0, the helper, in none)
        assert 0 not in set(surf.spheres.tolist())
        assert stage.meshes[0].n_points == plain.meshes[0].n_points
        helper = moved.world_positions()[POSE, 0]
        pts = np.asarray(stage.meshes[0].points)
        H = stage.framing.height
        # Every drawn point is near the body's own points, none between them and the helper.
        body = moved.world_positions(include_end_sites=True)[POSE, 1:]
        near_body = np.linalg.norm(pts[:, None] - body[None], axis=-1).min(axis=1)
        assert near_body.max() < 0.3 * H
        if np.linalg.norm(body - helper, axis=-1).min() > 0.2 * H:  # (the static root, far from the body)
            assert np.linalg.norm(pts - helper, axis=-1).min() > 0.2 * H
    finally:
        stage.close()
        plain.close()
