"""Type-2 (task) constraints: world position and/or orientation of a point at a frame.

A *point* is a column of ``motion.world_positions(include_end_sites=True)``: joints
``0..J-1``, then End Sites ``J..J+E-1`` in skeleton order. End Sites are named
``"<Joint>_End"`` after the joint they hang from.

The JSON constraint document (``mocapfit fit --constraints C.json``)::

    {"constraints": [
      {"joint": "LeftFoot",  "frames": [90, 130], "hold": true},
      {"joint": "RightHand", "frame": 200, "offset": [1.5, 0, 0]},
      {"joint": "Head",      "frame": 50, "position": [0.0, 17.2, 3.1], "weight": 2.0}
    ]}

Per entry: ``joint`` (name, or ``"<Joint>_End"``); ``frame`` (0-based) or ``frames``
``[first, last]`` (inclusive); at most one of ``hold: true`` (the source world position
at ``first``), ``offset: [dx, dy, dz]`` (the source world position at each frame plus
that vector) and ``position: [x, y, z]`` (absolute); optional ``orientation``: a world
quaternion ``[x, y, z, w]`` or the string ``"hold"`` (the source world rotation at
``first``), joints only; optional ``weight`` > 0 (default 1). All in file units.
Optional ``"comment"`` / ``"note"`` / ``"name"`` strings are ignored, in an entry and
at the top level, where ``"limits"`` and ``"hinges"`` (``mocapfit.fitting.limits``) are the other
keys. Any other key is refused (the closest known one suggested): a typo is never a
silently ignored constraint. :func:`read_spec` reads a file strictly
(``mocapfit.textinput``: UTF-8, bounded, no key given twice, finite numbers).
"""

from dataclasses import dataclass

import numpy as np

from mocapfit import quat, textinput
from mocapfit.body import point_chains, point_index, point_name
from mocapfit.errors import InputError, MocapfitError
from mocapfit.fk import world_points_and_rotations, world_rotations
from mocapfit.validate import check_lengths

_NOTES = {"comment", "note", "name"}
_KNOWN_KEYS = {"joint", "frame", "frames", "hold", "offset", "position", "orientation", "weight", *_NOTES}
DOCUMENT_KEYS = {"constraints", "limits", "hinges", *_NOTES}  # a constraints document's top level


def read_spec(path):
    """The parsed JSON document of the constraints file ``path``, read strictly
    (``textinput.load_json``); InputError (MissingFileError if absent) naming it."""
    return textinput.load_json(path, "constraints file")


@dataclass(frozen=True)
class Constraint:
    """One constrained point at one frame.

    point: column of ``motion.world_positions(include_end_sites=True)``.
    frame: 0-based frame of the motion being fitted.
    position: (3,) world target in file units, or None (orientation only).
    orientation: (4,) world quaternion (x, y, z, w) of a joint, or None.
    weight: relative importance (> 0) when constraints of a frame conflict.
    """

    point: int
    frame: int
    position: np.ndarray | None
    orientation: np.ndarray | None = None
    weight: float = 1.0


def _vector(value, n, field, source):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected a list of {n} numbers, got {value!r}", source, field=field) from None
    if a.shape != (n,) or isinstance(value, (str, bytes)):
        raise InputError(f"expected a list of {n} numbers, got {value!r}", source, field=field)
    if not np.all(np.isfinite(a)):
        raise InputError("values must be finite numbers", source, field=field)
    if n == 3:  # a position or offset: within the lengths any motion may have
        check_lengths(a, source, field)
    return a


def _frame(value, num_frames, field, source):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise InputError(f"frame must be an integer, got {value!r}", source, field=field)
    if not 0 <= value < num_frames:
        raise InputError(f"frame {value} is out of range 0..{num_frames - 1}", source, field=field)
    return int(value)


def _source_positions(motion, first, last):
    """(last-first+1, P, 3) the source's world positions of every point at frames
    first..last: FK of those frames only, so a document costs what its entries name."""
    return motion[first:last + 1].world_positions(include_end_sites=True)


def from_spec(motion, spec, source="constraints"):
    """Constraints of the parsed JSON document ``spec`` on ``motion`` (the source motion
    that ``hold``/``offset`` refer to), one per (entry, frame), in document order.

    Raises InputError naming ``source`` and the entry's field (e.g.
    ``constraints[2].joint``) for unknown joints, out-of-range frames and wrong shapes.
    """
    if isinstance(spec, dict):
        textinput.check_keys(spec, DOCUMENT_KEYS, source)  # first: "constraint" is a typo of "constraints"
    if not isinstance(spec, dict) or "constraints" not in spec:
        raise InputError('expected a JSON object {"constraints": [...]}', source)
    entries = spec["constraints"]
    if not isinstance(entries, list):
        raise InputError("expected a list", source, field="constraints")
    skel = motion.skeleton
    F = motion.num_frames
    J = skel.num_joints
    out = []
    for i, entry in enumerate(entries):
        where = f"constraints[{i}]"
        if not isinstance(entry, dict):
            raise InputError("each constraint must be a JSON object", source, field=where)
        textinput.check_keys(entry, _KNOWN_KEYS, source, at=where, what="field")
        if "joint" not in entry or not isinstance(entry["joint"], str):
            raise InputError("missing joint name", source, field=f"{where}.joint")
        try:
            point = point_index(skel, entry["joint"])
        except MocapfitError as e:
            raise InputError(str(e), source, field=f"{where}.joint") from None
        if ("frame" in entry) == ("frames" in entry):
            raise InputError('give exactly one of "frame" or "frames": [first, last]', source, field=where)
        if "frame" in entry:
            first = last = _frame(entry["frame"], F, f"{where}.frame", source)
        else:
            fr = entry["frames"]
            if not isinstance(fr, list) or len(fr) != 2:
                raise InputError(f"expected [first, last], got {fr!r}", source, field=f"{where}.frames")
            first = _frame(fr[0], F, f"{where}.frames[0]", source)
            last = _frame(fr[1], F, f"{where}.frames[1]", source)
            if last < first:
                raise InputError(f"last frame {last} is before first frame {first}", source, field=f"{where}.frames")
        kinds = [k for k in ("hold", "offset", "position") if k in entry]
        if len(kinds) > 1:
            raise InputError(f"give at most one of hold, offset, position (got {', '.join(kinds)})", source, field=where)
        if "hold" in entry and entry["hold"] is not True:
            raise InputError(f"hold must be true, got {entry['hold']!r}", source, field=f"{where}.hold")
        weight = entry.get("weight", 1.0)
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not np.isfinite(weight) or weight <= 0:
            raise InputError(f"weight must be a positive number, got {weight!r}", source, field=f"{where}.weight")
        orient = entry.get("orientation")
        if orient is not None and point >= J:
            raise InputError("an End Site has no orientation; constrain its joint instead", source,
                             field=f"{where}.orientation")
        frames = range(first, last + 1)
        if not kinds:
            positions = [None] * len(frames)
            if orient is None:
                raise InputError("nothing to constrain: give hold, offset, position or orientation", source, field=where)
        elif kinds[0] == "hold":
            positions = [_source_positions(motion, first, first)[0, point].copy()] * len(frames)
        elif kinds[0] == "offset":
            off = _vector(entry["offset"], 3, f"{where}.offset", source)
            positions = list(_source_positions(motion, first, last)[:, point] + off)
        else:
            p = _vector(entry["position"], 3, f"{where}.position", source)
            positions = [p] * len(frames)
        if orient is None:
            q = None
        elif orient == "hold":
            q = motion[first:first + 1].fk()[1][0, point].copy()
        else:
            q = _vector(orient, 4, f"{where}.orientation", source)
            n = np.linalg.norm(q)
            if n < 1e-9:
                raise InputError("orientation quaternion must be nonzero", source, field=f"{where}.orientation")
            q = quat.normalize(q)
        for f, p in zip(frames, positions):
            out.append(Constraint(point=point, frame=f, position=None if p is None else np.array(p, dtype=float),
                                  orientation=None if q is None else np.array(q), weight=float(weight)))
    return merge_duplicates(out)


def merge_duplicates(constraints):
    """One constraint per (point, frame): entries that name the same point at the same
    frame become one whose position (and orientation) is their weight-weighted mean and
    whose weight is their sum, i.e. the least-squares compromise the IK would otherwise
    fight its way to, without one IK target per duplicate. Order: first appearance."""
    groups = {}
    for c in constraints:
        groups.setdefault((int(c.point), int(c.frame)), []).append(c)
    if len(groups) == len(constraints):
        return list(constraints)
    out = []
    for (point, frame), cs in groups.items():
        if len(cs) == 1:
            out.append(cs[0])
            continue
        w = np.array([c.weight for c in cs])
        pos = [(c.weight, c.position) for c in cs if c.position is not None]
        position = None if not pos else sum(wi * p for wi, p in pos) / sum(wi for wi, _ in pos)
        ori = [(c.weight, c.orientation) for c in cs if c.orientation is not None]
        orientation = None
        if ori:
            ref = ori[0][1]
            # q and -q are one rotation: align signs before averaging.
            total = sum(wi * (q if np.dot(q, ref) >= 0 else -q) for wi, q in ori)
            orientation = quat.normalize(total) if np.linalg.norm(total) > 1e-9 else ref
        out.append(Constraint(point=point, frame=frame, position=position, orientation=orientation,
                              weight=float(w.sum())))
    return out


def world_rotations_at(skeleton, rotations, rows, num_rows, joints=None):
    """World rotations ``(num_rows, J, 4)`` computed at the rows ``rows (n,)`` (ints: the
    constrained frames' rows with an orientation target) only, from their local
    ``rotations (n, J, 4)``; zeros at the other rows, which no orientation error reads.
    joints: None, or the joints wanted (``ConstraintSet.joints``): NaN at the others."""
    out = np.zeros((num_rows,) + np.shape(rotations)[1:])
    out[rows] = world_rotations(skeleton.parents, rotations, joints)
    return out


class ConstraintSet:
    """Constraints as arrays, for measuring where they stand on a motion, as often as a
    fit needs to: frame (N,), point (N,), pos (N, 3) and ori (N, 4) per constraint (NaN
    rows: none); frames (C,) the distinct constrained frames (sorted), row (N,) each
    constraint's row among them and by_frame[r] the constraints of frames[r]; joints
    (n,) the joints the constraints read (their points' chains up to the root, sorted):
    their errors need forward kinematics of these alone."""

    def __init__(self, constraints, motion):
        F = motion.num_frames
        P = motion.num_joints + len(motion.skeleton.end_site_parents)
        for c in constraints:
            if not 0 <= c.frame < F:
                raise MocapfitError(f"constraint frame {c.frame} out of range 0..{F - 1}")
            if not 0 <= c.point < P:
                raise MocapfitError(f"constraint point {c.point} out of range 0..{P - 1}")
        self.list = list(constraints)
        self.skeleton = motion.skeleton
        self.frame = np.array([c.frame for c in constraints], dtype=int)
        self.point = np.array([c.point for c in constraints], dtype=int)
        self.pos = np.array([c.position if c.position is not None else [np.nan] * 3 for c in constraints], float).reshape(-1, 3)
        self.ori = np.array([c.orientation if c.orientation is not None else [np.nan] * 4 for c in constraints], float).reshape(-1, 4)
        self.frames = np.unique(self.frame)
        self.row = np.searchsorted(self.frames, self.frame)
        self.joints = point_chains(motion.skeleton, self.point)
        self.by_frame = [[] for _ in self.frames]
        for c, r in zip(self.list, self.row):
            self.by_frame[r].append(c)

    def per_frame_all(self, flags):
        """(C,) True where every constraint of that constrained frame has its
        ``flags (N,)`` True."""
        out = np.ones(len(self.frames), dtype=bool)
        np.logical_and.at(out, self.row, flags)
        return out

    def position_errors(self, points):
        """Achieved positions (N, 3) and position errors (N,) in file units (0 without a
        position) from ``points (C, P, 3)``: every point's world position at ``frames``."""
        got = points[self.row, self.point]
        return got, np.where(np.isnan(self.pos[:, 0]), 0.0, np.linalg.norm(np.nan_to_num(self.pos) - got, axis=-1))

    def errors(self, motion, points=None, rotations=None):
        """Achieved positions (N, 3) and position errors (N,) in file units (0 without a
        position), orientation errors (N,) in radians (0 without an orientation): forward
        kinematics of the constrained frames and the joints they read (``joints``) only,
        once (positions and rotations in one pass). points: None, or ``(C, P, 3)`` the positions of every point at ``frames``
        when the caller has them (then only the world rotations are computed, and only
        where an orientation is constrained); rotations: None, or ``(C, J, 4)`` the
        world rotations at ``frames`` (read where an orientation is constrained)."""
        has_o = ~np.isnan(self.ori[:, 0])
        wq = rotations
        if points is None:
            sub = motion[self.frames]  # only here: a caller with the points has its own rows
            points, wq = world_points_and_rotations(sub.skeleton, sub.translations, sub.rotations, self.joints)
        got, pe = self.position_errors(points)
        oe = np.zeros(len(pe))
        if has_o.any():
            if wq is None:
                rows = np.unique(self.row[has_o])
                wq = world_rotations_at(motion.skeleton, np.take(motion.rotations, self.frames[rows], axis=0), rows,
                                        len(self.frames), self.joints)
            oe[has_o] = quat.angle_between(wq[self.row[has_o], self.point[has_o]], self.ori[has_o])
        return got, pe, oe

    def rows(self, got, pe, oe, tol=None, ori_tol=None):
        """The report rows ``{"joint", "frame", "target", "achieved", "error"}`` (plus
        orientation fields and a weight where set, and ``"satisfied"`` given the position
        ``tol`` in file units and ``ori_tol`` in radians) from ``errors``' arrays."""
        report = []
        names = {}  # per point (a held foot is hundreds of rows)
        # Python floats of the same values (tolist), the degrees in one call (the same ufunc per element).
        achieved, errors, degrees = np.asarray(got).tolist(), np.asarray(pe).tolist(), np.degrees(oe).tolist()
        met = ((np.asarray(pe) <= tol) & (np.asarray(oe) <= ori_tol)).tolist() if tol is not None else None
        for i, c in enumerate(self.list):
            if c.point not in names:
                names[c.point] = point_name(self.skeleton, c.point)
            d = {
                "joint": names[c.point],
                "frame": int(c.frame),
                "target": None if c.position is None else [float(x) for x in c.position],
                "achieved": achieved[i],
                "error": errors[i],
            }
            if met is not None:
                d["satisfied"] = met[i]
            if c.orientation is not None:
                d["target_orientation"] = [float(x) for x in c.orientation]
                d["orientation_error_deg"] = degrees[i]
            if c.weight != 1.0:
                d["weight"] = float(c.weight)
            report.append(d)
        return report


def to_spec(skeleton, constraints):
    """A JSON-ready document (absolute positions, one entry per constraint) for ``constraints``;
    ``from_spec`` reads it back to the same constraints."""
    entries = []
    for c in constraints:
        e = {"joint": point_name(skeleton, c.point), "frame": int(c.frame)}
        if c.position is not None:
            e["position"] = [float(x) for x in c.position]
        if c.orientation is not None:
            e["orientation"] = [float(x) for x in c.orientation]
        if c.weight != 1.0:
            e["weight"] = float(c.weight)
        entries.append(e)
    return {"constraints": entries}
