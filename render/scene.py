"""The 3-D scene: skeletons as tubes and joint spheres over a gridded ground plane.

One :class:`Stage` holds one off-screen plotter with its actors built once; showing
another frame only rewrites point arrays and moves the camera, so a filmstrip or a
GIF costs one render per picture, not one scene per picture. The skeleton surface is
computed in numpy for all bones and joints of a pose at once.
"""

import numpy as np

from mocapfit.body import body_height, body_of, floor_level, up_axis_index
from mocapfit.errors import MocapfitError

from ._backend import new_plotter, pyvista, snapshot

# Clip i is drawn in COLOURS[i % len]; the plots use the same order, so "the second
# motion" is orange everywhere. Saturated hues, far apart, none of them grey.
COLOURS = (
    (0.12, 0.40, 0.85),  # blue
    (0.95, 0.45, 0.05),  # orange
    (0.15, 0.62, 0.20),  # green
    (0.62, 0.25, 0.75),  # purple
    (0.85, 0.12, 0.15),  # red
)
BACKGROUND = (0.96, 0.96, 0.96)
HIGHLIGHT_BACKGROUND = (1.0, 0.93, 0.72)  # panels/frames inside a transition
GROUND = (0.84, 0.84, 0.84)
GRID = (0.68, 0.68, 0.68)
CONTACT_ACTIVE = (0.10, 0.10, 0.10)
CONTACT_IDLE = (0.60, 0.60, 0.60)
TEXT = (0.15, 0.15, 0.15)

# Sizes as fractions of the body height, so every clip looks alike whatever its units.
BONE_RADIUS = 0.014
JOINT_RADIUS = 0.022
CONTACT_RADIUS = 0.06
TUBE_SIDES = 10
VIEW_ANGLE = 30.0  # degrees, vertical
YAW = np.radians(25.0)  # turn from a pure side view, so depth shows
PITCH = np.radians(12.0)  # look down onto the ground


def colour(i):
    return COLOURS[i % len(COLOURS)]


def lighter(rgb, amount=0.45):
    return tuple(c + (1.0 - c) * amount for c in rgb)


def darker(rgb, amount=0.25):
    return tuple(c * (1.0 - amount) for c in rgb)


# -- geometry in numpy -------------------------------------------------------------------
def bone_pairs(skeleton):
    """(B, 2) point indices (parent, child) of every bone, End Sites included (their
    point index is J + e, as in ``world_positions(include_end_sites=True)``)."""
    J = skeleton.num_joints
    joints = np.stack([skeleton.parents[1:], np.arange(1, J)], axis=1)
    ends = np.stack([skeleton.end_site_parents, J + np.arange(len(skeleton.end_site_parents))], axis=1)
    return np.concatenate([joints, ends.reshape(-1, 2)]).astype(int)


def _unit_sphere():
    pv = pyvista()
    s = pv.Sphere(radius=1.0, theta_resolution=12, phi_resolution=8)
    pts = np.asarray(s.points, dtype=float)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    return pts, np.asarray(s.faces).reshape(-1, 4)[:, 1:]


def drawn_parts(skeleton):
    """What a picture draws of a skeleton: the bones ``(B, 2)`` (``bone_pairs``) and the
    points that get a joint sphere, without the helper roots the body model finds
    above the pelvis (a static ``joint_Root`` at the origin, a root-motion bone on the
    ground): they are no part of the body, and drawn they make a pole from the hips to
    wherever the helper stays."""
    bones = bone_pairs(skeleton)
    points = np.arange(skeleton.num_joints + len(skeleton.end_site_parents))
    helpers = np.asarray(body_of(skeleton).helpers, dtype=int)
    if len(helpers):
        bones = bones[~np.isin(bones[:, 0], helpers)]
        points = points[~np.isin(points, helpers)]
    return bones, points


class SkeletonSurface:
    """Tubes and spheres for K poses of one skeleton, with fixed topology.

    bones: (B, 2) point pairs; points: P points per pose; spheres: the points that get
    a joint sphere. ``arrays(pos)`` turns world positions ``(K, P, 3)``
    into surface points and normals, vectorised.
    """

    def __init__(self, bones, num_points, poses, bone_radius, joint_radius, spheres):
        self.bones = np.asarray(bones, dtype=int).reshape(-1, 2)
        self.P = int(num_points)
        self.spheres = np.asarray(spheres, dtype=int).reshape(-1)
        self.K = int(poses)
        self.rb = float(bone_radius)
        self.rj = float(joint_radius)
        self.sphere, sphere_tris = _unit_sphere()
        B, n, m = len(self.bones), TUBE_SIDES, len(self.sphere)
        ang = 2 * np.pi * np.arange(n) / n
        self.cos, self.sin = np.cos(ang), np.sin(ang)
        # Faces: per pose, B tubes of n quads, then the spheres of their triangles.
        S = len(self.spheres)
        per_pose = B * 2 * n + S * m
        i = np.arange(n)
        tube = np.stack([i, (i + 1) % n, n + (i + 1) % n, n + i], axis=1)  # (n, 4) in one tube
        tubes = tube[None] + (2 * n * np.arange(B))[:, None, None]  # (B, n, 4)
        spheres = sphere_tris[None] + (B * 2 * n + m * np.arange(S))[:, None, None]
        quads = tubes.reshape(-1, 4)[None] + (per_pose * np.arange(self.K))[:, None, None]
        tris = spheres.reshape(-1, 3)[None] + (per_pose * np.arange(self.K))[:, None, None]
        quads = np.concatenate([np.full(quads.shape[:2] + (1,), 4), quads], axis=2).reshape(-1)
        tris = np.concatenate([np.full(tris.shape[:2] + (1,), 3), tris], axis=2).reshape(-1)
        self.faces = np.concatenate([quads, tris])
        self.n_points = self.K * per_pose

    def arrays(self, pos):
        """Surface points and unit normals ``(K * per_pose, 3)`` for ``pos (K, P, 3)``."""
        pos = np.asarray(pos, dtype=float).reshape(self.K, self.P, 3)
        a = pos[:, self.bones[:, 0]]  # (K, B, 3)
        b = pos[:, self.bones[:, 1]]
        axis = b - a
        length = np.linalg.norm(axis, axis=-1, keepdims=True)
        u = np.where(length > 1e-12, axis / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])
        helper = np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        v1 = np.cross(u, helper)
        v1 /= np.linalg.norm(v1, axis=-1, keepdims=True)
        v2 = np.cross(u, v1)
        ring = self.cos[:, None] * v1[..., None, :] + self.sin[:, None] * v2[..., None, :]  # (K,B,n,3)
        tube_pts = np.concatenate([a[..., None, :] + self.rb * ring, b[..., None, :] + self.rb * ring], axis=2)
        tube_nrm = np.concatenate([ring, ring], axis=2)
        sph_pts = pos[:, self.spheres, None, :] + self.rj * self.sphere  # (K, S, m, 3)
        sph_nrm = np.broadcast_to(self.sphere, sph_pts.shape)
        K = self.K
        pts = np.concatenate([tube_pts.reshape(K, -1, 3), sph_pts.reshape(K, -1, 3)], axis=1).reshape(-1, 3)
        nrm = np.concatenate([tube_nrm.reshape(K, -1, 3), sph_nrm.reshape(K, -1, 3)], axis=1).reshape(-1, 3)
        return pts, nrm


def discs(centres, normal_axis, radius, sides=24):
    """Flat discs on the ground: points ``(C*sides, 3)`` and VTK polygon faces."""
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    ang = 2 * np.pi * np.arange(sides) / sides
    a1, a2 = [k for k in range(3) if k != normal_axis]
    ring = np.zeros((sides, 3))
    ring[:, a1] = radius * np.cos(ang)
    ring[:, a2] = radius * np.sin(ang)
    pts = (c[:, None, :] + ring[None]).reshape(-1, 3)
    idx = np.arange(len(c) * sides).reshape(-1, sides)
    faces = np.concatenate([np.full((len(c), 1), sides), idx], axis=1).reshape(-1)
    return pts, faces


def polylines(paths):
    """Points and VTK line cells for a list of ``(n_i, 3)`` paths (n_i >= 2 kept)."""
    paths = [np.asarray(p, dtype=float) for p in paths if len(p) >= 2]
    if not paths:
        return np.zeros((0, 3)), np.zeros(0, dtype=int)
    pts = np.concatenate(paths)
    cells, start = [], 0
    for p in paths:
        cells.append(np.concatenate([[len(p)], start + np.arange(len(p))]))
        start += len(p)
    return pts, np.concatenate(cells)


# -- the motions as the stage sees them ------------------------------------------------
class Clip:
    """One motion's world positions (all points) and drawing facts."""

    def __init__(self, motion, index, up):
        self.motion = motion
        self.index = index
        self.colour = colour(index)
        self.pos = motion.world_positions(include_end_sites=True)  # (F, P, 3)
        self.F, self.P = self.pos.shape[:2]
        if self.F == 0:
            raise MocapfitError("cannot render a motion with no frames")
        self.bones, self.spheres = drawn_parts(motion.skeleton)  # (helper roots are not drawn)
        self.end_sites = motion.num_joints + np.arange(len(motion.skeleton.end_site_parents))
        self.up = up
        # The camera frames the body, not helper bones (a static root at the origin while
        # the body walks metres away): its points, its travelling pelvis, its feet.
        body = body_of(motion.skeleton)
        self.body_pts = np.asarray(body.body_points())
        self.pelvis = 0 if body.pelvis is None else int(body.pelvis)
        self.body = self.pos[:, self.body_pts]  # (F, Pb, 3)
        self.height = body_height(motion, self.pos, up)
        self.floor = floor_level(motion, self.pos, up)


class Framing:
    """Where the camera looks from: a horizontal 'right' axis along the main direction
    of travel, the up axis, and a view direction turned by YAW and tilted by PITCH."""

    def __init__(self, clips, up):
        self.up = up
        u = np.zeros(3)
        u[up] = 1.0
        horiz = [k for k in range(3) if k != up]
        all_pos = np.concatenate([c.body.reshape(-1, 3) for c in clips])
        self.ground = float(min(c.floor for c in clips))  # the lowest clip's floor (its feet)
        self.height = float(np.median([c.height for c in clips])) or 1.0
        root = clips[0].pos[:, clips[0].pelvis]
        travel = root[-1] - root[0]
        travel[up] = 0.0
        if np.linalg.norm(travel) < 0.3 * self.height:
            # Little net travel: the direction the root spreads most, else the body's width.
            pts = (root if np.ptp(root[:, horiz], axis=0).max() > 0.1 * self.height else all_pos)[:, horiz]
            pts = pts - pts.mean(axis=0)
            w, v = np.linalg.eigh(pts.T @ pts)
            travel = np.zeros(3)
            travel[horiz] = v[:, -1]
        r = travel / (np.linalg.norm(travel) or 1.0)
        f = np.cross(u, r)  # looking along f with r to the right and u up
        # Turn the camera about the up axis, then tilt it down.
        f = np.cos(YAW) * f + np.sin(YAW) * np.cross(u, f)
        f = np.cos(PITCH) * f - np.sin(PITCH) * u
        f /= np.linalg.norm(f)
        self.forward = f
        self.right = np.cross(f, u) / np.linalg.norm(np.cross(f, u))
        self.view_up = np.cross(self.right, f)
        self.u = u

    def fit_distance(self, half_w, half_h, aspect, margin=1.08):
        """Camera distance at which a box of half extents (right, up) fills the view,
        times ``margin``."""
        t = np.tan(np.radians(VIEW_ANGLE) / 2)
        return max(half_h / t, half_w / (t * aspect)) * margin

    def extents(self, pts, centre):
        """Half extents of points (N, 3) around ``centre`` along right and view-up."""
        d = pts - centre
        return np.abs(d @ self.right).max(), np.abs(d @ self.view_up).max()


class Stage:
    """One off-screen plotter showing one or more motions frame by frame.

    motions: list of Motion; frame indices are the first motion's (others are drawn at
    the same index and hidden past their end). contacts: objects with ``.point``,
    ``.start``, ``.end`` (exclusive) and ``.position (3,)``, in the first motion's
    frames. highlight: (start, end) frames, end exclusive, drawn with a tinted
    background. camera: "follow" (centred on the root each frame, fixed distance and
    direction) or "fixed" (framing the whole motion). fit_frames: frames whose poses
    the follow camera must fit (default all). centre_on: "pose" (the middle of the
    pose on screen: steady panels) or "root" (smooth camera paths for animations).
    trail_frames: how many frames of End Site trails to draw before (and, with
    future_trails, after) the shown frame. multi_samples: MSAA samples (1: off).
    """

    def __init__(self, motions, size, *, labels=None, contacts=None, highlight=None,
                 trajectories=True, camera="follow", fit_frames=None, trail_frames=None,
                 frame_labels=True, centre_on="pose", future_trails=True, margin=1.08,
                 multi_samples=None):
        pv = pyvista()
        if not motions:
            raise MocapfitError("nothing to render: no motions given")
        if camera not in ("follow", "fixed"):
            raise MocapfitError(f"unknown camera mode '{camera}', expected follow or fixed")
        self.motions = list(motions)
        up = up_axis_index(self.motions[0])
        self.clips = [Clip(m, i, up) for i, m in enumerate(self.motions)]
        self.F = self.clips[0].F
        self.framing = fr = Framing(self.clips, up)
        self.size = (int(size[0]), int(size[1]))
        self.aspect = self.size[0] / self.size[1]
        self.camera_mode = camera
        self.highlight = None if highlight is None else (int(highlight[0]), int(highlight[1]))
        self.contacts = list(contacts or [])
        self.trajectories = trajectories
        self.frame_labels = frame_labels
        self.centre_on = centre_on
        self.future_trails = future_trails
        self.margin = float(margin)
        fps = self.motions[0].fps or 30.0
        self.trail = int(round(0.5 * fps)) if trail_frames is None else int(trail_frames)
        H = fr.height

        pl = self.plotter = new_plotter(self.size, multi_samples)
        pl.set_background(BACKGROUND)
        self.renderer = pl.renderer

        # Ground and grid over the whole horizontal range of every clip, plus a margin.
        horiz = [k for k in range(3) if k != up]
        allp = np.concatenate([c.body.reshape(-1, 3) for c in self.clips])
        # (Wide enough that the near edge stays out of view of the camera, which may
        # stand several body heights away when two clips are far apart.)
        reach = 2.0 * H + 1.5 * np.ptp(allp[:, horiz], axis=0).max()
        lo = allp[:, horiz].min(axis=0) - reach
        hi = allp[:, horiz].max(axis=0) + reach
        step = H / 2
        lo = np.floor(lo / step) * step
        hi = np.ceil(hi / step) * step
        quad = np.zeros((4, 3))
        quad[:, up] = fr.ground
        quad[:, horiz[0]] = [lo[0], hi[0], hi[0], lo[0]]
        quad[:, horiz[1]] = [lo[1], lo[1], hi[1], hi[1]]
        plane = pv.PolyData(quad, np.array([4, 0, 1, 2, 3]))
        pl.add_mesh(plane, color=GROUND, lighting=False, reset_camera=False)
        lines = []
        eps = 0.002 * H
        for axis_i, (a, b) in enumerate(zip(lo, hi)):
            other = 1 - axis_i
            for v in np.arange(a, b + step / 2, step):
                seg = np.zeros((2, 3))
                seg[:, up] = fr.ground + eps
                seg[:, horiz[axis_i]] = v
                seg[:, horiz[other]] = [lo[other], hi[other]]
                lines.append(seg)
        gp, gc = polylines(lines)
        pl.add_mesh(pv.PolyData(gp, lines=gc), color=GRID, line_width=1, lighting=False, reset_camera=False)

        # Skeletons: one mesh per clip, rewritten in place for each frame.
        self.surfaces, self.meshes, self.actors = [], [], []
        for c in self.clips:
            surf = SkeletonSurface(c.bones, c.P, 1, BONE_RADIUS * H, JOINT_RADIUS * H, spheres=c.spheres)
            pts, nrm = surf.arrays(c.pos[:1])
            mesh = pv.PolyData(pts, surf.faces)
            mesh.point_data["Normals"] = nrm
            mesh.point_data.active_normals_name = "Normals"
            actor = pl.add_mesh(mesh, color=c.colour, smooth_shading=False, specular=0.2,
                                ambient=0.25, diffuse=0.8, reset_camera=False)
            self.surfaces.append(surf)
            self.meshes.append(mesh)
            self.actors.append(actor)

        # Trajectories: the root's whole path on the ground, and trails of the
        # End Sites (hands, feet, head) around the shown frame.
        self.trail_meshes = []
        if trajectories:
            for c in self.clips:
                path = c.pos[:, c.pelvis].copy()
                path[:, up] = fr.ground + 2 * eps
                pp, pc = polylines([path])
                if len(pp):
                    pl.add_mesh(pv.PolyData(pp, lines=pc), color=darker(lighter(c.colour, 0.3), 0.1),
                                line_width=2, lighting=False, reset_camera=False)
                tm = pv.PolyData(np.zeros((2, 3)), lines=np.array([2, 0, 1]))
                ta = pl.add_mesh(tm, color=lighter(c.colour, 0.35), line_width=2, lighting=False,
                                 reset_camera=False)
                self.trail_meshes.append((tm, ta))

        # Foot plants: a disc on the ground under each contact, dark while it holds.
        self.contact_meshes = None
        if self.contacts:
            cen = np.array([np.asarray(k.position, dtype=float) for k in self.contacts]).reshape(-1, 3)
            cen[:, up] = fr.ground + 3 * eps
            self.contact_centres = cen
            self.contact_ranges = np.array([(int(k.start), int(k.end)) for k in self.contacts])
            meshes = []
            for col in (CONTACT_IDLE, CONTACT_ACTIVE):
                dp, df = discs(cen[:1], up, CONTACT_RADIUS * H)
                m = pv.PolyData(dp, df)
                a = pl.add_mesh(m, color=col, lighting=False, reset_camera=False)
                meshes.append((m, a))
            self.contact_meshes = meshes

        # Text: the frame number and time, the clips' labels bottom left in their colours.
        # (At the top: feet and ground fill the bottom of a panel, the sky is mostly empty.)
        # A plain text actor at a fixed size: pyvista's corner annotations ("upper_edge")
        # fit their font to the window on every change of text, 20 ms of a GIF frame's 30.
        self.text = None
        if frame_labels:
            w, h = self.size
            self.text = pl.add_text("", position=(w / 2, h - 3), color=TEXT)
            prop = self.text.GetTextProperty()
            prop.SetFontSize(int(np.clip(h // 30, 10, 18)))
            prop.SetJustificationToCentered()
            prop.SetVerticalJustificationToTop()
        self.label_actors = []
        if labels:
            h = self.size[1]
            for i, lab in enumerate(labels):
                self.label_actors.append(pl.add_text(str(lab), position=(6, 6 + 15 * (len(labels) - 1 - i)), font_size=8,
                                                     color=darker(colour(i), 0.1)))

        # Camera.
        self._setup_camera(fit_frames)

    # -- camera ----------------------------------------------------------------------
    def _setup_camera(self, fit_frames):
        fr = self.framing
        H = fr.height
        frames = np.arange(self.F) if fit_frames is None else np.asarray(fit_frames, dtype=int)
        if self.camera_mode == "fixed":
            pts = np.concatenate([c.body.reshape(-1, 3) for c in self.clips])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            lo[fr.up] = fr.ground
            centre = (lo + hi) / 2
            hw, hh = fr.extents(np.array(np.meshgrid(*zip(lo, hi))).T.reshape(-1, 3), centre)
            self.fixed_centre = centre
            self.distance = fr.fit_distance(hw, hh, self.aspect, self.margin)
            return
        # Follow: the focal point rides on the root horizontally; its height and the
        # distance are fixed so that every pose of fit_frames fits.
        top = max(float(c.body[np.clip(frames, 0, c.F - 1)][..., fr.up].max()) for c in self.clips)
        self.centre_height = fr.ground + 0.5 * (top - fr.ground)
        hw = hh = 0.0
        for f in frames:
            pts = self._pose_points(f)
            w, h = fr.extents(pts, self._follow_centre(f, pts))
            hw, hh = max(hw, w), max(hh, h)
        hh = max(hh, 0.5 * (top - fr.ground) + 0.05 * H)
        self.distance = fr.fit_distance(hw + 0.05 * H, hh, self.aspect, self.margin)

    def _pose_points(self, f):
        return np.concatenate([c.body[min(f, c.F - 1)] for c in self.clips if f < c.F] or [self.clips[0].body[-1]])

    def _follow_centre(self, f, pts=None):
        fr = self.framing
        pts = self._pose_points(f) if pts is None else pts
        if self.centre_on == "root":
            roots = [c.pos[f, c.pelvis] for c in self.clips if f < c.F] or [self.clips[0].pos[-1, self.clips[0].pelvis]]
            centre = np.mean(roots, axis=0)
        else:  # the middle of the pose along the screen's horizontal axis
            s = pts @ fr.right
            centre = pts.mean(axis=0)
            centre += ((s.max() + s.min()) / 2 - centre @ fr.right) * fr.right
        centre[fr.up] = self.centre_height
        return centre

    def set_camera(self, position, focal_point, view_up):
        """Put the camera somewhere by hand (tests use a fixed camera)."""
        cam = self.plotter.camera
        cam.position = tuple(map(float, position))
        cam.focal_point = tuple(map(float, focal_point))
        cam.up = tuple(map(float, view_up))
        cam.view_angle = VIEW_ANGLE
        self.renderer.ResetCameraClippingRange()

    def _aim(self, f):
        fr = self.framing
        centre = self.fixed_centre if self.camera_mode == "fixed" else self._follow_centre(f)
        self.set_camera(centre - self.distance * fr.forward, centre, fr.view_up)

    # -- frames ----------------------------------------------------------------------
    def show(self, f, aim=True, note=""):
        """Pose every clip at frame ``f`` (clips shorter than f are hidden)."""
        f = int(f)
        if not 0 <= f < self.F:
            raise MocapfitError(f"frame {f} is outside the motion's 0..{self.F - 1}")
        for c, surf, mesh, actor in zip(self.clips, self.surfaces, self.meshes, self.actors):
            visible = f < c.F
            actor.SetVisibility(visible)
            if visible:
                pts, nrm = surf.arrays(c.pos[f:f + 1])
                mesh.points = pts
                mesh.point_data["Normals"] = nrm
                mesh.point_data.active_normals_name = "Normals"
        if self.trajectories:
            for c, (tm, ta) in zip(self.clips, self.trail_meshes):
                lo = max(0, f - self.trail)
                hi = min(c.F, f + (self.trail if self.future_trails else 0) + 1)
                if f >= c.F or hi - lo < 2 or len(c.end_sites) == 0:
                    ta.SetVisibility(False)
                    continue
                paths = list(np.transpose(c.pos[lo:hi, c.end_sites], (1, 0, 2)))
                tp, tc = polylines(paths)
                tm.copy_from(pyvista().PolyData(tp, lines=tc))
                ta.SetVisibility(True)
        if self.contact_meshes:
            active = (self.contact_ranges[:, 0] <= f) & (f < self.contact_ranges[:, 1])
            for (m, a), sel in zip(self.contact_meshes, (~active, active)):
                if sel.any():
                    dp, df = discs(self.contact_centres[sel], self.framing.up, CONTACT_RADIUS * self.framing.height)
                    m.copy_from(pyvista().PolyData(dp, df))
                a.SetVisibility(bool(sel.any()))
        inside = self.highlight is not None and self.highlight[0] <= f < self.highlight[1]
        self.plotter.set_background(HIGHLIGHT_BACKGROUND if inside else BACKGROUND)
        if self.text is not None:
            t = f * float(self.motions[0].frame_time)
            label = f"{f}  {t:.2f}s" + note
            self.text.SetInput(label)
        if aim:
            self._aim(f)

    def show_labels(self, visible):
        for a in self.label_actors:
            a.SetVisibility(bool(visible))

    def snapshot(self):
        """The current picture as (H, W, 3) uint8."""
        return snapshot(self.plotter)

    def close(self):
        self.plotter.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
