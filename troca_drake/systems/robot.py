"""Adds one TROCA robot (MiR100 base + UR5 arm on its deck) to the plant.

Paper section 3 and Fig. 2: a MiR100 base, a UR5 arm and internal package
slots.  The base is the planar x/y/yaw chain of models/mir100; the UR5 of
models/ur5 is welded at robot_geometry.ARM_MOUNT.  Every joint has an implicit
PD actuator fed through the plant's per-model-instance desired_state port.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, ModelInstanceIndex, PdControllerGains

from troca_drake import paths, robot_geometry as geo
from troca_drake.systems.ur5_kinematics import ACTUATOR_NAMES

# PD gains checked stable at 1-50 robots on SAP, 0.01 s (shared/notes).
BASE_XY_GAINS = PdControllerGains(p=4e4, d=4e3)
BASE_YAW_GAINS = PdControllerGains(p=4e3, d=4e2)
# Stiff enough that gravity sags the tool centre point by under 2 mm (UR's own
# controller compensates gravity; an implicit PD has to out-stiffen it).
ARM_GAINS = PdControllerGains(p=2e4, d=2e2)


@dataclass(frozen=True)
class RobotHandles:
    """What later build steps need to know about one robot in the plant."""

    name: str
    base: ModelInstanceIndex
    arm: ModelInstanceIndex
    base_body_index: int     # index into the plant's body_poses output
    tcp_body_index: int      # body carrying the tool centre point (wrist_3_link)
    X_TcpBody: RigidTransform  # tcp frame in that body's frame


def _parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    parser.SetAutoRenaming(True)
    return parser


# The robot's AR tag is on both sides and the back of the base.
ROBOT_TAG_SIDE = 0.22


def add_robot_tags(plant: MultibodyPlant, handles: "RobotHandles", tag_id: int, dictionary: str,
                   cache_dir: str) -> None:
    """Mount the robot's AR tag on its left, right and rear faces."""
    from pydrake.geometry import GeometryInstance, IllustrationProperties, Mesh, PerceptionProperties
    from troca_drake.systems import tags
    from troca_drake.systems.world import facing_tag_pose
    mesh = Mesh(tags.tag_mesh(tag_id, dictionary, ROBOT_TAG_SIDE, cache_dir))
    body = plant.get_body(BodyIndex(handles.base_body_index))
    z = geo.DECK_HEIGHT / 2 + 0.02
    for side, yaw, (x, y) in (("left", math.pi / 2, (0.0, geo.BASE_WIDTH / 2 + 0.002)),
                              ("right", -math.pi / 2, (0.0, -geo.BASE_WIDTH / 2 - 0.002)),
                              ("back", math.pi, (-geo.BASE_LENGTH / 2 - 0.002, 0.0))):
        instance = GeometryInstance(facing_tag_pose(x, y, z, yaw), mesh,
                                    tags.tag_geometry_name(handles.name, tag_id, side))
        instance.set_illustration_properties(IllustrationProperties())
        instance.set_perception_properties(PerceptionProperties())
        plant.RegisterVisualGeometry(body, instance)


def add_robot_footprint(plant: MultibodyPlant, scene_graph, handles: "RobotHandles") -> None:
    """The base's proximity box, for the laser ray casters.

    Registered with SceneGraph directly on the plant's base frame rather than
    as plant collision geometry, so the plant computes no contact queries.
    """
    from pydrake.geometry import Box, GeometryInstance, ProximityProperties
    frame = plant.GetBodyFrameIdOrThrow(BodyIndex(handles.base_body_index))
    instance = GeometryInstance(RigidTransform([0, 0, geo.DECK_HEIGHT / 2]),
                                Box(geo.BASE_LENGTH, geo.BASE_WIDTH, geo.DECK_HEIGHT), f"{handles.name}/footprint")
    instance.set_proximity_properties(ProximityProperties())
    scene_graph.RegisterGeometry(plant.get_source_id(), frame, instance)


def add_robot(plant: MultibodyPlant, name: str, pose_xy_yaw) -> RobotHandles:
    """Add the robot `name` standing at (x, y, yaw) and return its handles."""
    base, = _parser(plant).AddModels(str(paths.MIR100_URDF))
    plant.RenameModelInstance(base, name)
    arm, = _parser(plant).AddModels(str(paths.UR5_URDF))
    plant.RenameModelInstance(arm, f"{name}_ur5")
    X_BM = RigidTransform(list(geo.ARM_MOUNT))
    plant.WeldFrames(plant.GetFrameByName("base_link", base),
                     plant.GetFrameByName("base_link", arm), X_BM)
    for joint_name, gains in (("x", BASE_XY_GAINS), ("y", BASE_XY_GAINS), ("yaw", BASE_YAW_GAINS)):
        actuator = plant.GetJointActuatorByName(f"{joint_name}_motor", base)
        actuator.set_controller_gains(gains)
    # By name: before Finalize, GetJointActuatorIndices(arm) is empty.
    for actuator_name in ACTUATOR_NAMES:
        plant.GetJointActuatorByName(actuator_name, arm).set_controller_gains(ARM_GAINS)
    x, y, yaw = pose_xy_yaw
    plant.GetJointByName("x", base).set_default_translation(x)
    plant.GetJointByName("y", base).set_default_translation(y)
    plant.GetJointByName("yaw", base).set_default_angle(yaw)
    tcp = plant.GetFrameByName("tcp", arm)
    return RobotHandles(
        name=name, base=base, arm=arm,
        base_body_index=int(plant.GetBodyByName("base_link", base).index()),
        tcp_body_index=int(tcp.body().index()),
        X_TcpBody=tcp.GetFixedPoseInBodyFrame(),
    )


def set_arm_default(plant: MultibodyPlant, handles: RobotHandles, q) -> None:
    """Start the arm at configuration q (the driver's home)."""
    for joint_index, angle in zip(plant.GetJointIndices(handles.arm), q):
        joint = plant.get_joint(joint_index)
        if joint.num_positions() == 1:
            joint.set_default_angle(float(angle))


def wrap_angle(a: float) -> float:
    """a wrapped into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def X_world_base(x: float, y: float, yaw: float) -> RigidTransform:
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])
