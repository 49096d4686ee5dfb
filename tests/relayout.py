"""Re-lay a clip the ways other motion libraries lay theirs out, without changing the
motion: the metamorphic tests (test_relayout.py) run every command on the original and
on each re-layout and compare.

Every function takes and returns a :class:`mocapfit.Motion` (no files). The world
positions of the original joints are unchanged by all but :func:`z_up_metres` (rotated
and scaled) and :func:`tpose_first` (one frame more); :func:`world_of` gives them back
by name in the original's frame.
"""

from fractions import Fraction

import numpy as np

from mocapfit import Skeleton, quat
from mocapfit.body.topology import point_names  # noqa: F401  (tests use relayout.point_names)
from mocapfit.skeleton import DEFAULT_ROOT_CHANNELS

# -- (a) a static root bone at the origin ------------------------------------------------


def static_root(motion, name="joint_Root", away=0.0, direction=(1.0, 0.0, 0.0)):
    """A static root bone ``name`` at the origin (identity, zero translation, 6
    channels, as Bandai-Namco-style rigs) above the old root; the body is moved by
    ``away`` file units along ``direction`` (ground) so that it plays far from the
    bone. Returns the new motion; joint j of the old is joint j+1 of the new."""
    skel = motion.skeleton
    F, J = motion.num_frames, skel.num_joints
    shift = away * np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    t = np.zeros((F, J + 1, 3))
    t[:, 1:] = motion.translations
    t[:, 1] += shift
    r = quat.identity((F, J + 1))
    r[:, 1:] = motion.rotations
    # The old root (parent -1) hangs from the new bone 0; every other parent shifts by one.
    new = Skeleton((name,) + skel.names, np.concatenate([[-1], skel.parents + 1]),
                   np.vstack([np.zeros(3), skel.offsets]), skel.end_site_parents + 1, skel.end_site_offsets,
                   (DEFAULT_ROOT_CHANNELS,) + skel.channels)
    hint = None
    if motion.euler_hint is not None:
        hint = np.concatenate([np.zeros((F, 1, 3)), motion.euler_hint], axis=1)
        hint[:, 1] = np.nan  # the old root's translation changed
    return motion.replace(skeleton=new, translations=t, rotations=r, euler_hint=hint)


def root_motion_bone(motion, name="root", up=1):
    """A root bone ``name`` carrying the root motion (Unreal / Mixamo "in place" export):
    it follows the hips' ground projection at floor height 0, unrotated; the hips are
    animated relative to it."""
    m = static_root(motion, name)
    t = m.translations.copy()
    ground = t[:, 1].copy()
    ground[:, up] = 0.0
    t[:, 0] = ground
    t[:, 1] -= ground
    return m.replace(translations=t)


def looped(motion, copies, up=1, skip=1):
    """``copies`` copies of the clip (its first ``skip`` frames dropped) one after the
    other, each starting where the one before ended (translated on the ground, not
    rotated): a walk that travels ``copies`` times as far. The seams are not smooth;
    for measures that do not look at accelerations (up axis, height)."""
    m = motion[skip:]
    parts_t, parts_r = [], []
    shift = np.zeros(3)
    for _ in range(copies):
        t = m.translations.copy()
        t[:, 0] += shift
        parts_t.append(t)
        parts_r.append(m.rotations)
        step = m.translations[-1, 0] - m.translations[0, 0]
        step[up] = 0.0
        shift = shift + step
    return m.replace(translations=np.concatenate(parts_t), rotations=np.concatenate(parts_r), euler_hint=None)


# -- (b) Z-up and metres -----------------------------------------------------------------


def z_up_metres(motion, meters_per_unit):
    """The world turned +90° about X (Y-up becomes Z-up) and every length in metres
    (``meters_per_unit``: the file's unit). Root rotation and translation carry the
    turn; offsets, End Sites and translations the scale."""
    s = float(meters_per_unit)
    turn = quat.exp(np.array([np.pi / 2, 0.0, 0.0]))
    skel = motion.skeleton
    t = motion.translations * s
    t[:, 0] = quat.rotate(turn, t[:, 0])
    r = motion.rotations.copy()
    r[:, 0] = quat.normalize(quat.mul(turn, r[:, 0]))
    new = skel.replace(offsets=skel.offsets * s, end_site_offsets=skel.end_site_offsets * s)
    return motion.replace(skeleton=new, translations=t, rotations=r, euler_hint=None, up_axis=None,
                          meters_per_unit=None)


def world_turn_scale(points, meters_per_unit):
    """Original world points ``(..., 3)`` as :func:`z_up_metres` lays them."""
    turn = quat.exp(np.array([np.pi / 2, 0.0, 0.0]))
    return quat.rotate(turn, np.asarray(points, dtype=float) * meters_per_unit)


# -- (c) 6 channels on every joint -------------------------------------------------------


def six_channels(motion):
    """Position channels on every joint (holding the OFFSET in every frame, as Eyes
    Japan and Bandai files do)."""
    skel = motion.skeleton
    pos = ("Xposition", "Yposition", "Zposition")
    chans = tuple(DEFAULT_ROOT_CHANNELS if p < 0 else tuple(c) if any(x.endswith("position") for x in c)
                  else pos + tuple(c) for p, c in zip(skel.parents, skel.channels))
    return motion.replace(skeleton=skel.replace(channels=chans), euler_hint=None)


# -- (d) names ----------------------------------------------------------------------------
# CMU's 31 joints in their file order (MotionBuilder names); every convention below lists
# the same joints in the same order. Joints a convention has no word for (CMU's
# zero-length LHipJoint, LowerBack, Neck, finger bases) get the name a rig of that family
# would give an extra bone, or one that says nothing.
CMU = ("Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg",
       "RightLeg", "RightFoot", "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
       "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb",
       "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb")


def _sided(spelling, sides, center, legs, spine, arms):
    """31 names from a convention's words in CMU's order: ``spelling`` (e.g. "{n}_{s}") writes
    a word ``{n}`` of side ``{s}``; the text before its first brace prefixes every name, since
    a family that tags its bones tags the center and spine joints as well."""
    prefix = spelling[:spelling.index("{")]
    left, right = sides.split()

    def of_sides(words):
        return [spelling.format(s=side, n=w) for side in (left, right) for w in words.split()]

    return (prefix + center, *of_sides(legs), *(prefix + w for w in spine.split()), *of_sides(arms))


# The families that spell every joint of a side alike. Per convention: the spelling of a
# side's joint, the left and right side words, then CMU's center joint, five leg joints,
# six spine joints and seven arm joints.
_SIDED = {
    "3dsmax_biped": ("Bip01 {s} {n}", "L R", "Pelvis", "PelvisSide Thigh Calf Foot Toe0",
                     "Spine Spine1 Spine2 Neck Neck1 Head",
                     "Clavicle UpperArm Forearm Hand Finger1 Finger11 Finger0"),
    "mixamo": ("mixamorig:{s}{n}", "Left Right", "Hips", "HipJoint UpLeg Leg Foot ToeBase",
               "Spine Spine1 Spine2 Neck Neck1 Head", "Shoulder Arm ForeArm Hand HandIndex0 HandIndex1 HandThumb1"),
    "unreal": ("{n}_{s}", "l r", "pelvis", "pelvis_side thigh calf foot ball",
               "spine_01 spine_02 spine_03 neck_01 neck_02 head",
               "clavicle upperarm lowerarm hand index_metacarpal index_01 thumb_01"),
    "unity_humanoid": ("{s}{n}", "Left Right", "Hips", "Pelvis UpperLeg LowerLeg Foot Toes",
                       "Spine Chest UpperChest Neck UpperNeck Head",
                       "Shoulder UpperArm LowerArm Hand IndexMetacarpal IndexProximal ThumbProximal"),
    "upperleg_L": ("{n}_{s}", "L R", "Hips", "HipRoot UpperLeg LowerLeg Foot Toes",
                   "Spine Chest UpperChest Neck Neck2 Head", "Shoulder UpperArm LowerArm Hand Palm Index Thumb"),
    "lafan1": ("{s}{n}", "Left Right", "Hips", "HipJoint UpLeg Leg Foot Toe", "Spine Spine1 Spine2 Neck Neck1 Head",
               "Shoulder Arm ForeArm Hand HandPalm HandIndex HandThumb"),
    "smpl": ("{s}_{n}", "L R", "Pelvis", "PelvisSide Hip Knee Ankle Foot", "Spine1 Spine2 Spine3 Neck Neck1 Head",
             "Collar Shoulder Elbow Wrist Hand Index1 Thumb1"),
    "xsens_mvn": ("{s}{n}", "Left Right", "Pelvis", "PelvisSide UpperLeg LowerLeg Foot Toe",
                  "L5 L3 T8 Neck UpperNeck Head", "Shoulder UpperArm ForeArm Hand Carpal Index1 Thumb1"),
    "rokoko": ("{s}{n}", "Left Right", "Hips", "HipJoint Thigh Shin Foot Toe", "Spine1 Spine2 Spine3 Spine4 Neck Head",
               "Shoulder Arm ForeArm Hand FingerMetacarpal IndexProximal ThumbProximal"),
    "blender_rigify": ("DEF-{n}.{s}", "L R", "spine", "pelvis thigh shin foot toe",
                       "spine.001 spine.002 spine.003 spine.004 spine.005 spine.006",
                       "shoulder upper_arm forearm hand palm.01 f_index.01 thumb.01"),
    "eyesjapan": ("{s}{n}", "Left Right", "Hips", "HipRoot Hip Knee Ankle Toe", "Chest Chest2 Chest3 Neck Neck2 Head",
                  "Collar Shoulder Elbow Wrist Palm Finger Thumb"),
}

NAMING = {
    "cmu_motionbuilder": CMU,
    # CMU 131's own file (cgspeed's 3ds Max friendly release).
    "cgspeed_3dsmax": ("Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RHipJoint", "RightHip",
                       "RightKnee", "RightAnkle", "RightToe", "lowerback", "Chest", "Chest2", "lowerneck", "Neck",
                       "Head", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers",
                       "LThumb", "RightCollar", "RightShoulder", "RightElbow", "RightWrist", "rhand", "RFingers",
                       "RThumb"),
    **{convention: _sided(*words) for convention, words in _SIDED.items()},
    # Names that say nothing: the hierarchy and the rest pose must tell.
    "anonymous": tuple(f"bone{k:02d}" for k in range(31)),
}


def renamed(motion, convention):
    """The clip's 31 CMU joints renamed into ``convention`` (a key of NAMING), by index."""
    names = NAMING[convention]
    assert motion.num_joints == len(names), "the naming tables describe CMU's 31-joint skeleton"
    return motion.replace(skeleton=motion.skeleton.replace(names=names))


# -- (e) a T-pose first frame --------------------------------------------------------------


def tpose_first(motion):
    """A T-pose (the rest pose: every local rotation identity, as CMU's offsets are laid
    out) prepended as frame 0, at frame 0's root position and heading."""
    t0 = motion.translations[:1].copy()
    r0 = quat.identity((1, motion.num_joints))
    r0[0, 0] = motion.rotations[0, 0]
    t = np.concatenate([t0, motion.translations])
    r = np.concatenate([r0, motion.rotations])
    return motion.replace(translations=t, rotations=r, euler_hint=None)


# -- (f) a non-zero root OFFSET -----------------------------------------------------------


def root_offset(motion, offset=(-13.0, 38.0, 6.9)):
    """The root's OFFSET set to ``offset`` (Eyes Japan and LAFAN1 files carry one); the
    root's position channels replace it, so the motion is the same."""
    off = motion.skeleton.offsets.copy()
    off[0] = offset
    return motion.replace(skeleton=motion.skeleton.replace(offsets=off))


# -- (g) children in another order ----------------------------------------------------------


def reordered(motion):
    """Every joint's children listed in reverse order (spine before legs, right before
    left), joints renumbered depth first; End Sites follow their joints."""
    skel = motion.skeleton
    J = skel.num_joints
    order = []

    def visit(j):
        order.append(j)
        for c in reversed(skel.children(j)):
            visit(c)

    visit(0)
    new_of = np.empty(J, dtype=int)
    new_of[order] = np.arange(J)
    parents = np.array([-1 if skel.parents[j] < 0 else new_of[skel.parents[j]] for j in order])
    e_order = sorted(range(len(skel.end_site_parents)), key=lambda e: new_of[skel.end_site_parents[e]])
    new = Skeleton(tuple(skel.names[j] for j in order), parents, skel.offsets[order],
                   new_of[skel.end_site_parents[e_order]], skel.end_site_offsets[e_order],
                   tuple(skel.channels[j] for j in order))
    hint = None if motion.euler_hint is None else motion.euler_hint[:, order]
    return motion.replace(skeleton=new, translations=motion.translations[:, order],
                          rotations=motion.rotations[:, order], euler_hint=hint)


# -- comparing ----------------------------------------------------------------------------


def world_of(motion, names):
    """World positions ``(F, len(names), 3)`` of the named points (joints or
    ``<Joint>_End``)."""
    pos = motion.world_positions(include_end_sites=True)
    index = {n: p for p, n in enumerate(point_names(motion.skeleton))}
    return pos[:, [index[n] for n in names]]


def at_30(motion):
    """The clip resampled to 30 fps (cheap test inputs)."""
    from mocapfit.resample import resample

    return resample(motion, frame_time=Fraction(1, 30))


def twisted(motion, joints, degrees=110.0, axis=(0.3, 1.0, 0.2)):
    """The same world motion with each of ``joints`` (names) re-parameterised: its local
    rotations times a fixed turn R (``degrees`` about ``axis``), its children's offsets,
    local translations and rotations by R⁻¹, so that forward kinematics is unchanged and
    only the local numbers differ (a twisted spine, a flipped arm convention)."""
    skel = motion.skeleton
    ax = np.asarray(axis, dtype=float)
    R = quat.exp(np.radians(degrees) * ax / np.linalg.norm(ax))
    Ri = quat.conj(R)
    t, r = motion.translations.copy(), motion.rotations.copy()
    offsets, end_offsets = skel.offsets.copy(), skel.end_site_offsets.copy()
    for name in joints:
        j = skel.index(name)
        r[:, j] = quat.mul(r[:, j], R)
        for c in skel.children(j):
            offsets[c] = quat.rotate(Ri, offsets[c])
            t[:, c] = quat.rotate(Ri, t[:, c])
            r[:, c] = quat.mul(Ri, r[:, c])
        for e in np.flatnonzero(skel.end_site_parents == j):
            end_offsets[e] = quat.rotate(Ri, end_offsets[e])
    sk = skel.replace(offsets=offsets, end_site_offsets=end_offsets)
    return motion.replace(skeleton=sk, translations=t, rotations=r, euler_hint=None)


# -- (h) a turning walk ------------------------------------------------------------------


def turning(motion, degrees_per_second, up=1, skip=1):
    """The clip (its first ``skip`` frames dropped) turned progressively about the
    vertical through the root: at time t the root's rotation and its path from frame 0 on
    are turned by ``degrees_per_second`` x t (counter-clockwise seen from above, a left
    turn, for positive rates): a straight walk becomes one along an arc, its pose
    unchanged."""
    m = motion[skip:]
    F = m.num_frames
    axis = np.zeros(3)
    axis[up] = 1.0
    theta = np.radians(degrees_per_second) * np.arange(F) * float(m.frame_time)
    turn = quat.exp(theta[:, None] * axis)  # (F, 4)
    t = m.translations.copy()
    step = np.diff(t[:, 0], axis=0)
    path = np.concatenate([t[:1, 0], t[0, 0] + np.cumsum(quat.rotate(turn[1:], step), axis=0)])
    t[:, 0] = path
    r = m.rotations.copy()
    r[:, 0] = quat.normalize(quat.mul(turn, r[:, 0]))
    return m.replace(translations=t, rotations=r, euler_hint=None)


def retimed(motion, factor):
    """The same frames played ``factor`` times slower (frame time x factor)."""
    return motion.replace(frame_time=motion.frame_time * Fraction(factor).limit_denominator(1000))


def noised(motion, degrees=0.5, seed=0):
    """Every joint's rotation turned by a small random rotation (about ``degrees``), the
    same for all frames of a joint plus a little per frame: another take of one motion."""
    rng = np.random.default_rng(seed)
    F, J = motion.num_frames, motion.num_joints
    v = np.radians(degrees) * (rng.standard_normal((1, J, 3)) + 0.2 * rng.standard_normal((F, J, 3)))
    v[:, 0] = 0.0  # the root keeps its path and heading
    return motion.replace(rotations=quat.normalize(quat.mul(motion.rotations, quat.exp(v))), euler_hint=None)


def scaled(motion, factor):
    """Every length times ``factor`` (the same rig in other units)."""
    skel = motion.skeleton
    return motion.replace(skeleton=skel.replace(offsets=skel.offsets * factor,
                                                end_site_offsets=skel.end_site_offsets * factor),
                          translations=motion.translations * factor, euler_hint=None, meters_per_unit=None)
