"""What each joint of a skeleton is: the one place every command asks (contacts, stitch,
fit, retarget, analysis, render, IK).

Roles
-----
``pelvis`` (the travelling joint, where the legs meet; it need not be the file's root),
``spine`` (the chain above the pelvis up to the chest, where the arms branch), ``neck``
(chain), ``head``, and per side ``"L"``/``"R"``: ``hip``, ``knee``, ``ankle``, ``toe``,
``toe_tip``, ``clavicle``, ``shoulder``, ``elbow``, ``wrist``. ``toe_tip`` is a *point*
(a joint, or an End Site column ``J + e`` of ``world_positions(include_end_sites=True)``);
every other role is a joint index.

How they are found
------------------
1. Names, across the conventions in common use: CMU MotionBuilder (``LeftUpLeg``,
   ``LHipJoint``), cgspeed / 3ds Max (``LeftHip``, ``lowerback``) and Biped
   (``Bip01 L Thigh``), Mixamo (``mixamorig:LeftForeArm``), the Unreal mannequin
   (``pelvis``, ``thigh_l``, ``calf_l``, ``ball_l``, ``upperarm_l``), Unity Humanoid
   (``LeftUpperLeg``, ``LeftToes``), ``UpperLeg_L``/``Toes_L`` style, LAFAN1, SMPL
   (``L_Hip``, ``L_Ankle``, ``L_Foot`` = the toe), Xsens MVN (``RightUpperLeg``, ``L5``,
   ``T8``), Rokoko (``LeftThigh``, ``LeftShin``), Blender Rigify (``DEF-thigh.L``,
   ``DEF-spine.003``), Eyes Japan. :func:`parse_name` reads a name as (side, base word,
   index); :func:`joint_roles` turns that into a role per joint.
2. Topology and rest geometry where names say nothing: the pelvis is the joint where two
   leg-like chains (three joints or more at distinct positions, one or two tips) and a
   torso (three tips or more) branch; along a leg, thigh and shin are the two longest
   consecutive bones (hip, knee, ankle), the next joint the toe, the last point the toe
   tip; the chest is where two arm-like chains branch off the torso (shoulder, elbow,
   wrist likewise), the remaining branch is neck and head.
3. Sides, where names give none, from a pose: left is ``up × forward`` with up from the
   feet to the head and forward the way the toes point (else the walking direction).

Where each part lives: :mod:`mocapfit.body.naming` (names and the role vocabulary),
:mod:`mocapfit.body.anatomy` (finding the roles), :mod:`mocapfit.body.model` (:class:`Body`,
:func:`body_of`, :func:`joint_roles`), :mod:`mocapfit.body.carriers` (helper roots,
calibration frames). This module is their one public face: the names below.

Joints above the pelvis are *helpers* (a static root bone at the origin, ``Root``,
``joint_Root``, ``Armature``, ``Reference``, or a root bone carrying root motion): see
:func:`carriage` for how commands carry them through.
"""

from .carriers import Carriage, calibration_frames, carriage
from .model import Body, body_of, joint_roles
from .naming import parse_name
from .topology import subtree_points

__all__ = ["Body", "Carriage", "body_of", "calibration_frames", "carriage", "joint_roles", "parse_name",
           "subtree_points"]


from mocapfit import lazy_names

# The rest of the names other packages import from this one, each loaded from its module
# when first asked for (limbs and mapping stay unloaded until the IK or a retarget asks;
# the imports above load the other modules).
__getattr__ = lazy_names(__name__, {
    "JointMap": "mapping",
    "MAP_KEYS": "mapping",
    "STANDING_PELVIS": "analysis",
    "body_height": "analysis",
    "build_map": "mapping",
    "descendants": "topology",
    "find_limbs": "limbs",
    "floor_level": "analysis",
    "guess_meters_per_unit": "analysis",
    "limb_of_point": "limbs",
    "point_index": "topology",
    "point_chains": "topology",
    "point_joint": "topology",
    "point_name": "topology",
    "point_names": "topology",
    "point_offset": "topology",
    "point_owner": "topology",
    "rest_height": "analysis",
    "rotation_chain": "topology",
    "up_axis_index": "analysis",
})
