"""build(scenario) -> the factory Diagram, from one DiagramBuilder.

It reads top to bottom: plant, world, robots, package custody, robot hardware
(drivers, battery, display), controllers, metrics, logging, visualisation.
Each robot's interface ports are exported as ``<robot>.<port>``; command inputs
are exported only where no controller drives them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pydrake.geometry import (Meshcat, MeshcatVisualizer,
                              MeshcatVisualizerParams, Role, SceneGraph)
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from troca_drake import robot_geometry as geo
from troca_drake.navigation import OccupancyGrid, grid_from_polygons, inflate
from troca_drake.scenario import Scenario, all_packages, pool_packages
from troca_drake.interfaces import SCAN_ANGLE_MIN, SCAN_FOV, ActionFeedback, pose7_from_xyz_yaw
from troca_drake.systems import logging as mcap_log
from troca_drake.systems.arm_driver import ArmDriver
from troca_drake.systems.base_driver import BaseDriver
from troca_drake.systems.battery import Battery, BatteryParams
from troca_drake.systems.display import RobotDisplay
from troca_drake.systems.metrics import FleetMetrics, TagMetrics
from troca_drake.systems.packages import PackageCustody
from troca_drake.systems.humans import HUMAN_RADIUS, HumanOperators, person_name
from troca_drake.systems.camera import add_cameras
from troca_drake.systems.demand import TransportDemand
from troca_drake.systems.general_manager import GeneralManager, add_general_manager
from troca_drake.systems.laser import add_lasers
from troca_drake.systems.network import Network, add_network, network_agents
from troca_drake.systems.phones import OperatorPhones
from troca_drake.systems.slam import Slam, static_landmark_tags
from troca_drake.systems.safety import ProtectiveFields
from troca_drake.systems.robot import (RobotHandles, add_robot, add_robot_footprint, add_robot_tags,
                                      set_arm_default)
from troca_drake.systems.scripted import ScriptedController, tour_script
from troca_drake.systems.ur5_kinematics import Q_HOME
from troca_drake.systems.world import WorldInfo, add_world, static_obstacles

CONTROLLERS = ("scripted", "baseline", "troca", "none")
MONITOR_PREFIX = "mind."   # controller outputs for logs and metrics only
# Driver and sensor rates (s).
DRIVER_PERIOD = 0.1
BATTERY_PERIOD = 0.5
# Ground-truth log rate for plots (s).
TRACE_PERIOD = 0.5
# SAP fails to converge once a robot comes to rest with joint velocities of
# ~1e-10 (reproduced from the state alone, with no contact in the scene); TAMSI
# integrates the same PD actuators without that failure.
PLANT_SOLVER = "sap"
# Clearance the known-map planner keeps from obstacles, beyond the footprint.
ROUTE_MARGIN = 0.15  # m


@dataclass
class RobotHardware:
    """The world-side systems of one robot and its interface ports."""

    handles: RobotHandles
    base_driver: BaseDriver
    arm_driver: ArmDriver
    battery: Battery
    display: RobotDisplay
    outputs: dict = field(default_factory=dict)   # interface name -> OutputPort
    inputs: dict = field(default_factory=dict)    # interface name -> InputPort
    command_sources: dict = field(default_factory=dict)  # interface name -> controller OutputPort


@dataclass
class Factory:
    scenario: Scenario
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    world: WorldInfo
    robots: dict[str, RobotHardware]
    custody: PackageCustody
    operations: Operations
    metrics: FleetMetrics
    tag_metrics: TagMetrics | None
    slams: dict[str, Slam]
    controllers: dict[str, LeafSystem]
    traces: dict[str, VectorLogSink]
    humans: HumanOperators | None
    visualizer: MeshcatVisualizer | None
    known_map: OccupancyGrid
    logger: mcap_log.McapLogger | None


def add_plant(builder: DiagramBuilder, scenario: Scenario) -> tuple[MultibodyPlant, SceneGraph]:
    # Unsampled output ports: the plant steps as a discrete update, and the
    # simulator need not redo its per-step bookkeeping for sampled outputs.
    config = MultibodyPlantConfig(time_step=scenario.time_step, discrete_contact_approximation=PLANT_SOLVER,
                                  use_sampled_output_ports=False)
    # Gravity stays on: with zero gravity a robot at rest gives SAP an all-zero
    # momentum scale and it stops converging (seen at rest after ~90 s).
    return AddMultibodyPlant(config, builder)


def static_map(scenario: Scenario, resolution: float = 0.1) -> OccupancyGrid:
    """The General Manager's map of the static factory (walls, cells, shelves, chargers)."""
    return grid_from_polygons(scenario.floor.size, [poly for _, poly in static_obstacles(scenario)],
                              resolution=resolution)


def known_map(scenario: Scenario, resolution: float = 0.1) -> OccupancyGrid:
    """The pre-built map an AGV fleet would have, inflated for the robot footprint."""
    return inflate(static_map(scenario, resolution), geo.FOOTPRINT_RADIUS + ROUTE_MARGIN)


def add_robot_hardware(builder: DiagramBuilder, plant: MultibodyPlant, handles: RobotHandles,
                       scenario: Scenario, robot_index: int) -> RobotHardware:
    cfg = scenario.robots[robot_index]
    name = cfg.name
    pose = (cfg.pose[0], cfg.pose[1], math.radians(cfg.pose[2]))
    base_driver = builder.AddSystem(BaseDriver(name, pose, scenario.seed, period=DRIVER_PERIOD))
    arm_driver = builder.AddSystem(ArmDriver(cfg.slots, period=DRIVER_PERIOD))
    arm_driver.set_name(f"{name}.arm_driver")
    docks = [(c.pose[0], c.pose[1], math.radians(c.pose[2])) for c in scenario.chargers]
    charge_power = max((c.power_w for c in scenario.chargers), default=320.0)
    battery = builder.AddSystem(Battery(BatteryParams.from_scenario(cfg.battery, charge_power_w=charge_power),
                                        cfg.battery.initial, docks, period=BATTERY_PERIOD))
    battery.set_name(f"{name}.battery")
    display = builder.AddSystem(RobotDisplay(name))

    base_state = plant.get_state_output_port(handles.base)
    arm_state = plant.get_state_output_port(handles.arm)
    builder.Connect(base_state, base_driver.GetInputPort("base_state"))
    builder.Connect(base_driver.GetOutputPort("desired_state"), plant.get_desired_state_input_port(handles.base))
    builder.Connect(arm_state, arm_driver.GetInputPort("arm_state"))
    builder.Connect(arm_driver.GetOutputPort("desired_state"), plant.get_desired_state_input_port(handles.arm))
    builder.Connect(base_state, battery.GetInputPort("base_state"))
    builder.Connect(arm_state, battery.GetInputPort("arm_state"))
    builder.Connect(battery.GetOutputPort("battery"), base_driver.GetInputPort("battery"))
    builder.Connect(battery.GetOutputPort("battery"), arm_driver.GetInputPort("battery"))
    set_arm_default(plant, handles, Q_HOME)
    return RobotHardware(
        handles, base_driver, arm_driver, battery, display,
        outputs={"move_feedback": base_driver.GetOutputPort("move_feedback"),
                 "arm_feedback": arm_driver.GetOutputPort("arm_feedback"),
                 "battery": battery.GetOutputPort("battery"),
                 "odometry": base_driver.GetOutputPort("odometry")},
        inputs={"move_to_position": base_driver.GetInputPort("move_to_position"),
                "arm_command": arm_driver.GetInputPort("arm_command"),
                "display_text": display.GetInputPort("display_text")})


def add_packages(builder, scene_graph, plant, scenario, world, robots: list[RobotHandles]) -> PackageCustody:
    custody = builder.AddSystem(PackageCustody(
        scene_graph, all_packages(scenario), world.locations, robots,
        {r.name: cfg.slots for r, cfg in zip(robots, scenario.robots)},
        world.tag_dictionary, world.cache_dir, people=scenario.humans.count, period=DRIVER_PERIOD,
        has_demand=scenario.demand.pattern != "none"))
    builder.Connect(custody.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(custody.source_id))
    builder.Connect(plant.get_body_poses_output_port(), custody.GetInputPort("body_poses"))
    return custody


def add_humans(builder, plant, scene_graph, scenario: Scenario, world: WorldInfo,
               robots: dict[str, RobotHardware], custody: PackageCustody) -> HumanOperators | None:
    """The people on the floor, wired to package custody (they move packages too)."""
    if scenario.humans.count == 0:
        return None
    humans = builder.AddSystem(HumanOperators(
        scene_graph, scenario, world.locations, static_obstacles(scenario),
        # Every package's tag, in custody's order: a person may take a pool package off a shelf.
        [hw.handles.base_body_index for hw in robots.values()], tuple(p.tag for p in all_packages(scenario))))
    builder.Connect(humans.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(humans.source_id))
    builder.Connect(plant.get_body_poses_output_port(), humans.GetInputPort("body_poses"))
    builder.Connect(custody.GetOutputPort("custody"), humans.GetInputPort("custody"))
    builder.Connect(custody.GetOutputPort("human_status"), humans.GetInputPort("human_status"))
    builder.Connect(humans.GetOutputPort("human_event"), custody.GetInputPort("human_event"))
    builder.Connect(humans.GetOutputPort("human_poses"), custody.GetInputPort("human_poses"))
    return humans


@dataclass
class Operations:
    """The factory's software side: the network, the GM, the phones and the demand."""

    network: Network
    gm: GeneralManager
    phones: OperatorPhones | None
    demand: TransportDemand | None


def add_operations(builder, scenario: Scenario, world: WorldInfo, custody: PackageCustody,
                   robots: dict[str, RobotHardware], db_path: str | None) -> Operations:
    """Network, General Manager (with its SQLite mirror), operators' phones and transport demand."""
    network = add_network(builder, network_agents(scenario), scenario)
    gm = add_general_manager(builder, scenario, network, db_path=db_path)
    demand = None
    if scenario.demand.pattern != "none":
        pool = pool_packages(scenario)
        demand = builder.AddSystem(TransportDemand(scenario, world.locations, tuple(p.tag for p in pool),
                                                   tuple(p.tag for p in all_packages(scenario))))
        builder.Connect(custody.GetOutputPort("custody"), demand.GetInputPort("custody"))
        builder.Connect(custody.GetOutputPort("demand_status"), demand.GetInputPort("demand_status"))
        builder.Connect(demand.GetOutputPort("demand_event"), custody.GetInputPort("demand_event"))
    phones = None
    if scenario.operators:
        phones = builder.AddSystem(OperatorPhones(scenario))
        for agent in phones.agents:
            builder.Connect(phones.GetOutputPort(f"{agent}.outbox"), network.GetInputPort(f"{agent}.outbox"))
            builder.Connect(network.GetOutputPort(f"{agent}.inbox"), phones.GetInputPort(f"{agent}.inbox"))
        if demand is not None:
            builder.Connect(demand.GetOutputPort("arrivals"), phones.GetInputPort("arrivals"))
    for name, hw in robots.items():
        hw.outputs["inbox"] = network.GetOutputPort(f"{name}.inbox")
        hw.inputs["outbox"] = network.GetInputPort(f"{name}.outbox")
    return Operations(network, gm, phones, demand)


def add_slam(builder, scenario: Scenario, robots: dict[str, RobotHardware]) -> dict[str, Slam]:
    """Each robot's SLAM node (GTSAM iSAM2) on its odometry, scans and tag detections."""
    landmarks = static_landmark_tags(scenario)
    slams = {}
    for cfg in scenario.robots:
        hw = robots[cfg.name]
        slam = builder.AddSystem(Slam(cfg.name, (cfg.pose[0], cfg.pose[1], math.radians(cfg.pose[2])),
                                      map_extent=(0.0, 0.0, *scenario.floor.size), landmark_tags=landmarks,
                                      # SLAM reads the driver's odometry one driver period late;
                                      # at the driver's rate its pose is always for t - DRIVER_PERIOD.
                                      odometry_delay=DRIVER_PERIOD, period=DRIVER_PERIOD))
        for port in ("odometry", "scan_front", "scan_back", "tag_detections"):
            builder.Connect(hw.outputs[port], slam.GetInputPort(port))
        hw.outputs["slam_pose"] = slam.GetOutputPort("slam_pose")
        hw.outputs["slam_degraded"] = slam.GetOutputPort("degraded")
        slams[cfg.name] = slam
    return slams


def add_protective_fields(builder, plant, robots: dict[str, RobotHardware],
                          humans: HumanOperators | None) -> ProtectiveFields:
    fields = builder.AddSystem(ProtectiveFields(list(robots), people=humans.count if humans else 0,
                                                period=DRIVER_PERIOD))
    if humans is not None:
        builder.Connect(humans.GetOutputPort("human_poses"), fields.GetInputPort("human_poses"))
    for name, hw in robots.items():
        builder.Connect(plant.get_state_output_port(hw.handles.base), fields.GetInputPort(f"{name}.base_state"))
        builder.Connect(hw.base_driver.GetOutputPort("motion_intent"), fields.GetInputPort(f"{name}.motion_intent"))
        stop = fields.GetOutputPort(f"{name}.protective_stop")
        builder.Connect(stop, hw.base_driver.GetInputPort("protective_stop"))
        hw.outputs["protective_stop"] = stop
    return fields


def connect_custody(builder, custody: PackageCustody, hardware: RobotHardware) -> None:
    name = hardware.handles.name
    arm = hardware.arm_driver
    builder.Connect(arm.GetOutputPort("gripper_event"), custody.GetInputPort(f"{name}.gripper_event"))
    builder.Connect(custody.GetOutputPort(f"{name}.gripper_status"), arm.GetInputPort("gripper_status"))
    occupancy = custody.GetOutputPort(f"{name}.slot_occupancy")
    builder.Connect(occupancy, arm.GetInputPort("slot_occupancy"))
    hardware.outputs["slot_occupancy"] = occupancy


def make_controller(kind: str, scenario: Scenario, index: int, grid: OccupancyGrid,
                    static: OccupancyGrid | None = None) -> LeafSystem:
    """The controller of robot `index`; it talks to the robot only through interface port names.
    `static` is the uninflated map of static structure (made from the scenario if not given)."""
    name = scenario.robots[index].name
    if kind == "scripted":
        return ScriptedController(name, tour_script(scenario, index, grid))
    if kind == "baseline":
        from troca_drake.systems.baseline import BaselineController
        return BaselineController(name, scenario, index, grid)
    if kind == "troca":
        from troca_drake.mind.agent import troca_agent
        return troca_agent(scenario, index, grid, static if static is not None else static_map(scenario))
    raise ValueError(f"unknown controller {kind!r}; choose one of {CONTROLLERS}")


def add_controllers(builder, scenario: Scenario, robots: dict[str, RobotHardware],
                    grid: OccupancyGrid, default: str | None) -> dict[str, LeafSystem]:
    """Each robot's controller, wired to its interface by port name: a controller input
    named like a robot output (feedback, battery, inbox...) reads it, and a controller
    output named like a robot input (move_to_position, arm_command, outbox...) drives it."""
    controllers = {}
    # One static map for the fleet's minds: the fields and inflations their perception
    # derives from it are cached per map object, so they are made once, not per robot.
    static = static_map(scenario)
    for i, cfg in enumerate(scenario.robots):
        kind = default or cfg.controller or scenario.controller
        if kind not in CONTROLLERS:
            raise ValueError(f"robots[{i}].controller: unknown controller {kind!r}; choose one of {CONTROLLERS}")
        if kind == "none":
            continue
        hw = robots[cfg.name]
        controller = builder.AddSystem(make_controller(kind, scenario, i, grid, static))
        for k in range(controller.num_input_ports()):
            port = controller.get_input_port(k)
            if port.get_name() not in hw.outputs:
                raise ValueError(f"controller {kind!r} reads {port.get_name()!r}, which is not a robot output")
            builder.Connect(hw.outputs[port.get_name()], port)
        for k in range(controller.num_output_ports()):
            port = controller.get_output_port(k)
            if port.get_name().startswith(MONITOR_PREFIX):
                continue    # the mind's monitoring vectors: logged, not wired to the robot
            if port.get_name() not in hw.inputs:
                raise ValueError(f"controller {kind!r} writes {port.get_name()!r}, which is not a robot input")
            builder.Connect(port, hw.inputs[port.get_name()])
            hw.command_sources[port.get_name()] = port
        controllers[cfg.name] = controller
    return controllers


def controllers_drive(controller: LeafSystem) -> tuple[str, ...]:
    """The robot command inputs a controller drives: the ones it has an output port for."""
    return tuple(controller.get_output_port(i).get_name() for i in range(controller.num_output_ports())
                 if not controller.get_output_port(i).get_name().startswith(MONITOR_PREFIX))


def export_interface(builder, robots: dict[str, RobotHardware], controllers) -> None:
    for name, hw in robots.items():
        for port, out in hw.outputs.items():
            builder.ExportOutput(out, f"{name}.{port}")
        for port, inp in hw.inputs.items():
            if name in controllers and port in controllers_drive(controllers[name]):
                continue
            builder.ExportInput(inp, f"{name}.{port}")


def add_metrics(builder, plant, scenario: Scenario, robots: dict[str, RobotHardware],
                humans: HumanOperators | None) -> FleetMetrics:
    names = [r.name for r in scenario.robots]
    metrics = builder.AddSystem(FleetMetrics(
        names, static_obstacles(scenario), tuple(scenario.floor.size),
        [r.battery.initial for r in scenario.robots], [r.pose for r in scenario.robots],
        people=humans.count if humans else 0, person_radius=HUMAN_RADIUS,
        period=1.0 / scenario.output.metrics_rate_hz))
    if humans is not None:
        builder.Connect(humans.GetOutputPort("human_poses"), metrics.GetInputPort("human_poses"))
    for name in names:
        hw = robots[name]
        builder.Connect(plant.get_state_output_port(hw.handles.base), metrics.GetInputPort(f"{name}.base_state"))
        builder.Connect(hw.outputs["battery"], metrics.GetInputPort(f"{name}.battery"))
        builder.Connect(hw.outputs["protective_stop"], metrics.GetInputPort(f"{name}.protective_stop"))
    return metrics


def add_traces(builder, plant, robots: dict[str, RobotHardware]) -> dict[str, VectorLogSink]:
    """Ground-truth and odometry traces (Drake log sinks, kept in the context) for plots."""
    traces = {}
    for name, hw in robots.items():
        traces[f"{name}.base_state"] = LogVectorOutput(plant.get_state_output_port(hw.handles.base), builder, TRACE_PERIOD)
        traces[f"{name}.battery"] = LogVectorOutput(hw.outputs["battery"], builder, TRACE_PERIOD)
        traces[f"{name}.odometry"] = LogVectorOutput(hw.outputs["odometry"], builder, TRACE_PERIOD)
        if "slam_pose" in hw.outputs:
            traces[f"{name}.slam_pose"] = LogVectorOutput(hw.outputs["slam_pose"], builder, TRACE_PERIOD)
    return traces


def add_mcap_log(builder, plant, scenario: Scenario, robots: dict[str, RobotHardware],
                 custody: PackageCustody, path: str, humans=None) -> mcap_log.McapLogger:
    """log.mcap: poses, odometry, battery, commands, feedback and custody, named like ROS topics."""
    logger = builder.AddSystem(mcap_log.McapLogger(path, 1.0 / scenario.output.log_rate_hz))
    logger.set_name("mcap_logger")
    # The messages built here have literal str keys: their topics are `plain` (TopicSpec).
    body_poses = plant.get_body_poses_output_port()
    frames = [(f"{name}/base_link", hw.handles.base_body_index) for name, hw in robots.items()]
    # The scanners' mounts too, so Foxglove can place the scans on the robots.
    mounts = [(f"{name}/base_link", f"{name}/laser_{side}", pose7_from_xyz_yaw(*mount))
              for name in robots for side, mount in (("front", geo.LASER_FRONT), ("back", geo.LASER_BACK))]
    tf = mcap_log.frame_transforms_topic("/tf", static=mounts)
    tf_spec = mcap_log.TopicSpec(tf.topic, tf.schema_name, tf.schema, lambda poses, t, f=tf.to_message: f(
        [("map", child, poses[i]) for child, i in frames], t), plain=True)
    builder.Connect(body_poses, logger.add_abstract_topic(tf_spec, body_poses.Allocate()))
    for name, hw in robots.items():
        base = plant.get_state_output_port(hw.handles.base)
        pose = mcap_log.pose_in_frame_topic(f"/{name}/pose", "map")
        builder.Connect(base, logger.add_vector_topic(
            mcap_log.TopicSpec(pose.topic, pose.schema_name, pose.schema,
                               lambda v, t, f=pose.to_message: f(v[:3], t), plain=True), 6))
        builder.Connect(hw.outputs["odometry"], logger.add_vector_topic(
            mcap_log.pose_in_frame_topic(f"/{name}/odometry", "odom"), 3))
        builder.Connect(hw.outputs["battery"], logger.add_vector_topic(mcap_log.json_topic(
            f"/{name}/battery", "troca.BatteryState", {"percentage": 100.0},
            lambda v, t: {"percentage": 100.0 * float(v[0])}, plain=True), 1))
        occupancy = hw.outputs["slot_occupancy"]
        builder.Connect(occupancy, logger.add_vector_topic(mcap_log.json_topic(
            f"/{name}/slot_occupancy", "troca.SlotOccupancy", {"occupied": [True]},
            lambda v, t: {"occupied": [bool(x > 0.5) for x in v]}, plain=True), occupancy.size(),
            only_on_change=True))
        for topic, source, example in (
                (f"/{name}/feedback/move", hw.outputs["move_feedback"], ActionFeedback("move")),
                (f"/{name}/feedback/arm", hw.outputs["arm_feedback"], ActionFeedback("pick"))):
            spec = mcap_log.json_topic(topic, "troca.ActionFeedback", mcap_log.as_record(example))
            builder.Connect(source, logger.add_abstract_topic(spec, None, only_on_change=True))
        for topic, port, schema in ((f"/{name}/cmd/move_to_position", "move_to_position", "troca.MoveToPosition"),
                                    (f"/{name}/cmd/arm", "arm_command", "troca.ArmCommand")):
            # Log what the controller sends, where a controller is attached.
            if port in hw.command_sources:
                spec = mcap_log.json_topic(topic, schema, {"type": "None"})
                builder.Connect(hw.command_sources[port], logger.add_abstract_topic(spec, None, only_on_change=True))
        for scanner in ("scan_front", "scan_back"):
            if scanner not in hw.outputs:
                continue
            spec = mcap_log.laser_scan_topic(f"/{name}/{scanner}", f"{name}/laser_{scanner[5:]}",
                                             SCAN_ANGLE_MIN, SCAN_ANGLE_MIN + SCAN_FOV)
            scan_spec = mcap_log.TopicSpec(spec.topic, spec.schema_name, spec.schema,
                                           lambda v, t, f=spec.to_message: f(v.ranges, v.stamp), plain=True)
            # One scan a second is plenty to look at and keeps the log small.
            builder.Connect(hw.outputs[scanner], logger.add_abstract_topic(
                scan_spec, None, every=max(1, round(scenario.output.log_rate_hz))))
        if "tag_detections" in hw.outputs:
            # The ARUCO node's output, as the paper's JSON string and as typed detections.
            spec = mcap_log.json_topic(
                f"/{name}/aruco", "troca.ArucoDetections",
                {"stamp": 0.0, "json": "[[],[]]", "left": [{"id": 1, "pose": [0.0] * 7}],
                 "right": [{"id": 1, "pose": [0.0] * 7}]},
                lambda v, t: {"stamp": v.stamp, "json": v.to_json(),
                              "left": [{"id": d.id, "pose": list(d.pose)} for d in v.left],
                              "right": [{"id": d.id, "pose": list(d.pose)} for d in v.right]}, plain=True)
            builder.Connect(hw.outputs["tag_detections"], logger.add_abstract_topic(spec, None, only_on_change=True))
        text = mcap_log.json_topic(f"/{name}/display", "troca.DisplayText", {"lines": ["text"]},
                                   lambda v, t: {"lines": list(v.lines)}, plain=True)
        builder.Connect(hw.display.GetOutputPort("shown_text"), logger.add_abstract_topic(text, None, only_on_change=True))
    custody_spec = mcap_log.json_topic("/packages/custody", "troca.PackageCustody",
                                       {"packages": [{"tag": 1, "kind": "location", "holder": "x", "slot": -1}]},
                                       lambda v, t: {"packages": [
                                           {"tag": info.tag, "kind": c.kind, "holder": c.holder, "slot": c.slot}
                                           for info, c in zip(custody.package_info, v.packages)]}, plain=True)
    builder.Connect(custody.GetOutputPort("custody"), logger.add_abstract_topic(custody_spec, None, only_on_change=True))
    if humans is not None:
        people = [person_name(k) for k in range(scenario.humans.count)]
        spec = mcap_log.json_topic("/humans", "troca.People", {"people": [{"name": "x", "x": 0.0, "y": 0.0}]},
                                   lambda v, t: {"people": [{"name": n, "x": float(v[2 * k]), "y": float(v[2 * k + 1])}
                                                            for k, n in enumerate(people)]}, plain=True)
        builder.Connect(humans.GetOutputPort("human_poses"), logger.add_vector_topic(spec, 2 * len(people)))
    return logger


def build(scenario: Scenario, *, controller: str | None = None, meshcat: Meshcat | None = None,
          cache_dir: str | None = None, log_path: str | None = None, db_path: str | None = None,
          senses: bool = True) -> Factory:
    """The whole factory of `scenario` as one Diagram.

    `senses=False` leaves out the lasers, cameras and SLAM (physics, drivers and
    the rest only): for benchmarks, and for controllers that need no perception.
    """
    builder = DiagramBuilder()
    plant, scene_graph = add_plant(builder, scenario)
    world = add_world(plant, scenario, cache_dir, scene_graph=scene_graph)
    handles = [add_robot(plant, r.name, (r.pose[0], r.pose[1], math.radians(r.pose[2]))) for r in scenario.robots]
    for h, r in zip(handles, scenario.robots):
        add_robot_tags(plant, h, r.tag, world.tag_dictionary, world.cache_dir)
    plant.Finalize()
    for h in handles:
        add_robot_footprint(plant, scene_graph, h)
    custody = add_packages(builder, scene_graph, plant, scenario, world, handles)
    robots = {h.name: add_robot_hardware(builder, plant, h, scenario, i) for i, h in enumerate(handles)}
    for hw in robots.values():
        connect_custody(builder, custody, hw)
    humans = add_humans(builder, plant, scene_graph, scenario, world, robots, custody)
    add_protective_fields(builder, plant, robots, humans)
    slams: dict[str, Slam] = {}
    if senses:
        for name, ports in add_lasers(builder, plant, scene_graph, robots, scenario).items():
            robots[name].outputs.update(ports)
        for name, ports in add_cameras(builder, plant, scene_graph, robots, scenario, world.tag_dictionary).items():
            robots[name].outputs.update(ports)
        slams = add_slam(builder, scenario, robots)
    operations = add_operations(builder, scenario, world, custody, robots, db_path)
    grid = known_map(scenario)
    controllers = add_controllers(builder, scenario, robots, grid, controller)
    export_interface(builder, robots, controllers)
    builder.ExportOutput(custody.GetOutputPort("custody"), "package_custody")
    metrics = add_metrics(builder, plant, scenario, robots, humans)
    tag_metrics = None
    if senses:
        tag_metrics = builder.AddSystem(TagMetrics(list(robots)))
        for name, hw in robots.items():
            builder.Connect(hw.outputs["tag_detections"], tag_metrics.GetInputPort(f"{name}.tag_detections"))
    traces = add_traces(builder, plant, robots)
    for name, controller in controllers.items():
        for k in range(controller.num_output_ports()):
            port = controller.get_output_port(k)
            if port.get_name().startswith(MONITOR_PREFIX):
                traces[f"{name}.{port.get_name()}"] = LogVectorOutput(port, builder, TRACE_PERIOD)
    logger = add_mcap_log(builder, plant, scenario, robots, custody, log_path, humans) if log_path else None
    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=1.0 / scenario.output.replay_fps, role=Role.kIllustration))
    diagram = builder.Build()
    diagram.set_name(scenario.name)
    return Factory(scenario, diagram, plant, scene_graph, world, robots, custody, operations, metrics, tag_metrics,
                   slams,
                   controllers, traces, humans, visualizer, grid, logger)
