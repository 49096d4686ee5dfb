"""Compare two motions point by point: how far apart are their joints, where, when.

The measure is the world-space distance between corresponding points (joints and End
Sites, ``Motion.world_positions(include_end_sites=True)``) frame by frame. Points
correspond by index when both motions have the same hierarchy, else by joint name
(exactly, then ignoring case, namespace prefixes such as ``mixamorig:`` and
punctuation), or through an explicit ``mapping``. Distances are in the file units of
the first motion ``a`` (``b`` is scaled onto them when both files say what a unit
is) and as a percentage of ``a``'s body height.
"""

import re
from dataclasses import dataclass, field

import numpy as np

from mocapfit.body import body_height as analysis_body_height
from mocapfit.body import point_names

from .errors import MocapfitError


def _normal(name):
    name = re.split(r"[:|]", name)[-1]
    return re.sub(r"[^0-9a-z]", "", name.lower())


def match_points(skel_a, skel_b, mapping=None):
    """Corresponding points of two skeletons.

    mapping: optional ``{joint name in a: joint name in b}``; it overrides name matching
        for the joints it names (their End Sites follow).
    Returns ``(ia, ib, how)``: index arrays into each skeleton's points (joints then End
    Sites) and ``"hierarchy"`` or ``"names"``. Raises MocapfitError when no joint matches
    or a mapping entry names an unknown joint.
    """
    na = point_names(skel_a)
    if mapping is None and skel_a.same_hierarchy(skel_b) and np.array_equal(
            skel_a.end_site_parents, skel_b.end_site_parents):
        n = len(na)
        return np.arange(n), np.arange(n), "hierarchy"
    pairs = {}
    for a_name, b_name in (mapping or {}).items():
        if a_name not in skel_a.names:
            raise MocapfitError(f"joint map: '{a_name}' is not a joint of the first motion")
        if b_name not in skel_b.names:
            raise MocapfitError(f"joint map: '{b_name}' is not a joint of the second motion")
        pairs[skel_a.index(a_name)] = skel_b.index(b_name)
    exact = {n: i for i, n in enumerate(skel_b.names)}
    loose = {}
    for i, n in enumerate(skel_b.names):
        loose.setdefault(_normal(n), i)
    used = set(pairs.values())
    for i, n in enumerate(skel_a.names):
        if i in pairs:
            continue
        j = exact.get(n, loose.get(_normal(n)))
        if j is not None and j not in used:
            pairs[i] = j
            used.add(j)
    if not pairs:
        raise MocapfitError("the two motions have no joint names in common (give a joint map)")
    ja = sorted(pairs)
    ia, ib = list(ja), [pairs[i] for i in ja]
    # End Sites correspond when their joints do (the first End Site of each joint).
    Ja, Jb = skel_a.num_joints, skel_b.num_joints
    for i in ja:
        ea, eb = skel_a.end_site_of(i), skel_b.end_site_of(pairs[i])
        if ea is not None and eb is not None:
            ia.append(Ja + ea)
            ib.append(Jb + eb)
    return np.array(ia), np.array(ib), "names"


def default_tolerance(motion, height=None):
    """1 mm when the motion says what a file unit is, else 0.05 % of its body height
    (about 1 mm for a person), in file units; the fitter's default too."""
    if motion.meters_per_unit:
        return 0.001 / motion.meters_per_unit
    h = analysis_body_height(motion) if height is None else height
    return 0.0005 * h


@dataclass
class Comparison:
    """What ``compare_motions`` found. Lengths in ``a``'s file units unless ``_pct``
    (percent of ``a``'s body height); frames are ``a``'s 0-based frame indices."""

    max_diff: float
    mean_diff: float
    max_diff_pct_height: float
    mean_diff_pct_height: float
    worst_joint: str
    worst_frame: int
    first_differing_frame: int  # None when every compared frame is within tolerance
    tolerance: float
    within_tolerance: bool
    body_height: float
    frames: tuple  # (a, b)
    fps: tuple  # (a, b)
    frame_count_differs: bool
    frame_rate_differs: bool
    frames_compared: int
    resampled: bool
    matched_by: str
    unit_scale: float  # b's lengths were multiplied by this to be in a's units
    joints: list = field(default_factory=list)  # per point: name, name_b, max, mean, frame
    unmatched: tuple = ((), ())  # point names of a and of b without a partner

    def to_dict(self):
        d = dict(self.__dict__)
        d["frames"], d["fps"] = list(self.frames), list(self.fps)
        d["unmatched"] = {"a": list(self.unmatched[0]), "b": list(self.unmatched[1])}
        return d

    def summary(self):
        """A few lines a person reads (used by the CLI and assertion messages)."""
        verdict = "within" if self.within_tolerance else "NOT within"
        lines = [
            f"max difference {self.max_diff:.6g} ({self.max_diff_pct_height:.4g} % of body height) "
            f"at joint {self.worst_joint}, frame {self.worst_frame}; mean {self.mean_diff:.6g} "
            f"({self.mean_diff_pct_height:.4g} %)",
            f"tolerance {self.tolerance:.6g}: {verdict}"
            + ("" if self.first_differing_frame is None else f"; first differing frame {self.first_differing_frame}"),
        ]
        if self.frame_count_differs:
            lines.append(f"frame counts differ: {self.frames[0]} vs {self.frames[1]} ({self.frames_compared} compared)")
        if self.frame_rate_differs:
            lines.append(f"frame rates differ: {self.fps[0]:g} vs {self.fps[1]:g} fps"
                         + (" (b resampled at a's frame times)" if self.resampled else ""))
        if self.unmatched[0] or self.unmatched[1]:
            lines.append(f"unmatched points: a {len(self.unmatched[0])}, b {len(self.unmatched[1])}")
        return "\n".join(lines)


def _sample(positions, frame_time_b, times):
    """Positions (F, P, 3) sampled at frame times ``times`` (seconds) by linear
    interpolation between frames (vectorised over all samples and points)."""
    u = np.asarray(times) / float(frame_time_b)
    i0 = np.clip(np.floor(u).astype(int), 0, len(positions) - 1)
    i1 = np.minimum(i0 + 1, len(positions) - 1)
    w = np.clip(u - i0, 0.0, 1.0)[:, None, None]
    return positions[i0] * (1 - w) + positions[i1] * w


def compare_motions(a, b, tolerance=None, tolerance_pct=None, mapping=None,
                    check_frame_count=True, check_frame_rate=True):
    """Compare motion ``b`` against motion ``a`` (the reference).

    tolerance: allowed max point distance in a's file units; or tolerance_pct: in percent
        of a's body height; neither: ``default_tolerance(a)``.
    mapping: optional ``{a joint name: b joint name}`` (see ``match_points``).
    check_frame_count / check_frame_rate: whether a difference in frame count or frame
        rate alone makes the result not within tolerance.
    Frames are compared from frame 0 over the frames both have; when the frame rates
    differ, b is sampled at a's frame times (linear in world positions) over the time
    both cover. Returns a ``Comparison``.
    """
    ia, ib, how = match_points(a.skeleton, b.skeleton, mapping)
    pa = a.world_positions(include_end_sites=True)
    pb = b.world_positions(include_end_sites=True)
    height = analysis_body_height(a, pa)
    scale = 1.0
    if a.meters_per_unit and b.meters_per_unit and a.meters_per_unit != b.meters_per_unit:
        scale = b.meters_per_unit / a.meters_per_unit
    if tolerance is None:
        tolerance = (tolerance_pct / 100.0 * height) if tolerance_pct is not None else default_tolerance(a, height)
    tolerance = float(tolerance)

    fa, fb = a.num_frames, b.num_frames
    rate_differs = abs(a.fps - b.fps) > 1e-4 * max(a.fps, b.fps)
    if rate_differs:
        times = np.arange(fa) * float(a.frame_time)
        n = int(np.searchsorted(times, b.duration + 1e-9, side="right"))
        qa = pa[:n, ia]
        qb = _sample(pb[:, ib], b.frame_time, times[:n]) * scale
    else:
        n = min(fa, fb)
        qa, qb = pa[:n, ia], pb[:n, ib] * scale
    if n == 0:
        raise MocapfitError("the motions have no frames in common to compare")
    dist = np.linalg.norm(qa - qb, axis=-1)  # (n, P)
    worst_frame, worst_point = np.unravel_index(int(np.argmax(dist)), dist.shape)
    max_diff = float(dist[worst_frame, worst_point])
    mean_diff = float(dist.mean())
    over = np.flatnonzero(dist.max(axis=1) > tolerance)
    count_differs = fa != fb
    first = int(over[0]) if len(over) else None
    if first is None and ((count_differs and check_frame_count) or (rate_differs and check_frame_rate)):
        first = n  # the first frame one of them lacks (or the first resampled one)
    within = (max_diff <= tolerance and not (count_differs and check_frame_count)
              and not (rate_differs and check_frame_rate))

    names_a, names_b = point_names(a.skeleton), point_names(b.skeleton)
    per_max, per_mean, per_frame = dist.max(axis=0), dist.mean(axis=0), dist.argmax(axis=0)
    pct = 100.0 / height if height > 0 else float("nan")
    joints = [
        {"joint": names_a[i], "joint_b": names_b[j], "max": float(m), "mean": float(mn),
         "max_pct_height": float(m * pct), "frame": int(f)}
        for i, j, m, mn, f in zip(ia, ib, per_max, per_mean, per_frame)
    ]
    ua = tuple(n_ for k, n_ in enumerate(names_a) if k not in set(ia.tolist()))
    ub = tuple(n_ for k, n_ in enumerate(names_b) if k not in set(ib.tolist()))
    return Comparison(
        max_diff=max_diff, mean_diff=mean_diff,
        max_diff_pct_height=max_diff * pct, mean_diff_pct_height=mean_diff * pct,
        worst_joint=names_a[ia[worst_point]], worst_frame=int(worst_frame),
        first_differing_frame=first, tolerance=tolerance, within_tolerance=bool(within),
        body_height=height, frames=(fa, fb), fps=(a.nominal_fps, b.nominal_fps),
        frame_count_differs=count_differs, frame_rate_differs=bool(rate_differs),
        frames_compared=int(n), resampled=bool(rate_differs), matched_by=how,
        unit_scale=scale, joints=joints, unmatched=(ua, ub),
    )
