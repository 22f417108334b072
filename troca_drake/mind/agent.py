"""One TROCA agent: MECA's System 1 and System 2 for one robot as a Drake Diagram (paper Fig. 3).

``troca_agent(scenario, index, grid)`` builds the Diagram named after the
robot; ``add_troca_agent(builder, scenario, index, grid)`` adds it to the
factory diagram (the factory wires it to the robot by port name, as every
controller).  The flow (DESIGN.md, "The mind"):

  sensory codelets -> Perception -> motivational codelets -> Drives memory
  Percept + drives -> multistep codelets -> Plan container -> ActivityTracking
  executive plan -> action codelets -> Motor Memory containers -> motor codelets
  PlanRequest -> System 2 (attention, map, Soar planning, consciousness, 1 Hz)
      -> the Global Workspace broadcast -> the multistep codelets' global inputs

Pipelining.  The System 1 codelets run every ``mind.period`` (5 Hz; the
slowly changing needs and errands every ``mind.slow_period``), and outputs come from
state, so each stage sees what the stage before wrote in an earlier update.
The stages are offset by ``stage_step`` (0.01 s, whatever the plant step), in flow
order, so a sensation reaches the motors within the same period instead of eight later.  The
scenario's ``mind`` section sets the period, the security distance and each
drive's priority and urgency threshold.

Ports.  Inputs are robot-interface outputs only (named as in
``interfaces.SENSOR_PORTS``): aruco_json, scan_front, scan_back, inbox,
battery, slam_pose, slam_degraded, move_feedback, arm_feedback,
slot_occupancy.  Outputs are the robot's command inputs (move_to_position,
arm_command, outbox, display_text) and two monitoring vectors that the
factory logs: ``mind.drives`` (the 8 drives' activations, in
``DRIVE_SLOTS`` order) and ``mind.plan`` ([index in PLAN_SLOTS of the
winning plan, -1 for none; its current step]).
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram, DiagramBuilder

from troca_drake.interfaces import abstract_value, replace
from troca_drake.leaf import LeafSystem
from troca_drake.mind import actions, motor, sensory
from troca_drake.mind.memory import MemoryContainer, MemoryObject
from troca_drake.mind.motivation import (DRIVE_SLOTS, MOTIVATIONAL_CODELETS, DriveParams, HumanCareShape,
                                         MotivationalParams)
from troca_drake.mind.multistep import (AvoidCollisionCodelet, AvoidParams, ExplorationCodelet,
                                        GoToEnergySpotCodelet, ProvideTransportationCodelet)
from troca_drake.mind.traffic import TrafficParams
from troca_drake.mind.perception import FactoryMap, PerceptionCodelet
from troca_drake.mind.plans import ActivityTrackingCodelet
from troca_drake.navigation import OccupancyGrid

MONITOR_PORTS = ("mind.drives", "mind.plan")
FAST_DRIVES = ("HumanCare", "DangerAvoidance", "Transportation")   # at the full System 1 rate
# Passages are negotiated only for conflicts this close ahead, and a robot with the right of
# way holds only while the other is really in its way (a 4 m horizon kept the fleet waiting).
TRAFFIC = TrafficParams(horizon=2.5, hold_margin=0.05, pass_clearance=0.05)
# The stages of one mind period are this far apart (docs/mind.md), whatever the plant step:
# a sensation reaches the motors 8 stages after it is read, and the human-care look-ahead
# (multistep.human_lookahead) counts on that latency.
STAGE_STEP = 0.01   # s


def stage_step(period: float) -> float:
    """The time between two stages of a mind running every `period` s."""
    return min(STAGE_STEP, period / 10)


# Plan container slots: AvoidCollision first, so it wins an evaluation tie.
PLAN_SLOTS = ("AvoidCollision", "GoToEnergySpot", "ProvideTransportation", "Exploration")
MOTOR_MEMORY = {"MIR100": ("MoveToLocation",), "UR5": ("Pick", "Place"), "Socket": ("Communication",),
                "Display": ("DisplayWriting",)}


class MindMonitor(LeafSystem):
    """Drive activations and the winning plan as vectors, for logs, metrics and the drives plot."""

    def __init__(self, robot: str):
        super().__init__()
        self.set_name(f"{robot}.MindMonitor")
        self._slots = self.DeclareAbstractInputPort("drive_slots", abstract_value(()))
        self._plan = self.DeclareAbstractInputPort("executive_plan", abstract_value(None))
        self.DeclareVectorOutputPort("drives", len(DRIVE_SLOTS), self._drives,
                                     prerequisites_of_calc={self._slots.ticket()})
        self.DeclareVectorOutputPort("plan", 2, self._winner, prerequisites_of_calc={self._plan.ticket()})

    def _drives(self, context, output):
        slots = self._slots.Eval(context) or ()
        output.SetFromVector([float(s.evaluation) if isinstance(s, MemoryObject) else 0.0 for s in
                              (tuple(slots) + (None,) * len(DRIVE_SLOTS))[:len(DRIVE_SLOTS)]])

    def _winner(self, context, output):
        mo = self._plan.Eval(context)
        plan = mo.value if isinstance(mo, MemoryObject) else None
        if plan is None or plan.requester not in PLAN_SLOTS:
            output.SetFromVector([-1.0, 0.0])
        else:
            output.SetFromVector([float(PLAN_SLOTS.index(plan.requester)), float(plan.current_step)])


def drive_params(mind, cls) -> MotivationalParams:
    """A motivational codelet's params with the scenario's priority / urgency threshold / security distance."""
    params = cls.params
    config = mind.drives.get(cls.drive_name)
    drive = params.drive
    if config is not None:
        drive = DriveParams(config.priority or drive.priority,
                            config.urgency_threshold or drive.urgency_threshold)
    shape = params.shape
    if isinstance(shape, HumanCareShape):
        shape = replace(shape, security_distance=mind.security_distance,
                        awareness_distance=max(shape.awareness_distance, mind.security_distance + 0.5))
    return MotivationalParams(drive, shape)


def add_system2(b: DiagramBuilder, robot: str, scenario, index: int, fmap: FactoryMap, grid: OccupancyGrid,
                percept, plan_request, global_inputs) -> None:
    """System 2 (paper 4.2, Fig. 14) at 1 Hz: attention, map, Soar planning, consciousness."""
    from troca_drake.mind.system2 import codelets as s2
    battery = scenario.robots[index].battery
    per_m = s2.energy_per_metre(battery.idle_power_w, s2.DRIVE_POWER_W, battery.capacity_wh)
    step = stage_step(scenario.mind.period)
    # Offsets inside the second, after System 1's multistep codelets have written their requests.
    request = b.AddSystem(s2.PlanRequestAttentionCodelet(robot, offset=5 * step))
    saliency = b.AddSystem(s2.SaliencyAttentionCodelet(robot, offset=5 * step))
    mapper = b.AddSystem(s2.MapUpdaterCodelet(robot, grid, fmap.grid, offset=5 * step))
    planning = b.AddSystem(s2.PlanningCodelet(robot, fmap, grid, per_m, offset=6 * step))
    consciousness = b.AddSystem(s2.ConsciousnessCodelet(robot, offset=7 * step))
    b.Connect(plan_request, request.GetInputPort("plan_request"))
    b.Connect(percept, saliency.GetInputPort("percept"))
    b.Connect(percept, mapper.GetInputPort("percept"))
    b.Connect(request.GetOutputPort("goal"), planning.GetInputPort("goal"))
    b.Connect(saliency.GetOutputPort("current_perception"), planning.GetInputPort("current_perception"))
    b.Connect(mapper.GetOutputPort("visuo_spatial"), planning.GetInputPort("visuo_spatial"))
    b.Connect(planning.GetOutputPort("plan"), consciousness.GetInputPort("plan"))
    for port in global_inputs:
        b.Connect(consciousness.GetOutputPort("broadcast"), port)


def troca_agent(scenario, index: int, grid: OccupancyGrid, static_grid: OccupancyGrid | None = None) -> Diagram:
    """The TROCA mind of robot `index` (see module doc).  `grid` is the inflated route map,
    `static_grid` the uninflated map of static structure (laser points on it are explained)."""
    robot = scenario.robots[index].name
    if static_grid is None:
        from troca_drake.factory import static_map
        static_grid = static_map(scenario)
    fmap = FactoryMap.from_scenario(scenario, robot, static_grid)
    b = DiagramBuilder()
    period = scenario.mind.period
    # Needs that change slowly are judged, and errands planned, at a lower rate; the
    # safety path (lasers -> Perception -> HumanCare / DangerAvoidance -> AvoidCollision ->
    # ActivityTracking -> actions -> motors) keeps the full rate.
    slow = max(period, scenario.mind.slow_period)
    step = stage_step(period)

    def stage(k: int) -> float:
        return k * step

    def add(system):
        return b.AddSystem(system)

    # Sensory codelets (stage 0) on the robot interface.
    camera = add(sensory.CameraCodelet(robot, period=max(period, 1.0 / scenario.sensing.camera_rate_hz),
                                       offset=stage(0)))
    laser = add(sensory.LaserRangeFinderCodelet(robot, period=period, offset=stage(0)))
    socket = add(sensory.SocketCodelet(robot, period=period, offset=stage(0)))
    battery = add(sensory.BatteryCodelet(robot, period=slow, offset=stage(0)))
    slam = add(sensory.SlamCodelet(robot, period=period, offset=stage(0)))
    feedback = add(sensory.FeedbackCodelet(robot, slots=scenario.robots[index].slots, period=period, offset=stage(0)))
    for system, ports in ((camera, ("aruco_json",)), (laser, ("scan_front", "scan_back")), (socket, ("inbox",)),
                          (battery, ("battery",)), (slam, ("slam_pose", "slam_degraded")),
                          (feedback, ("move_feedback", "arm_feedback", "slot_occupancy"))):
        for port in ports:
            b.ExportInput(system.GetInputPort(port), port)

    # Perception (stage 1).
    perception = add(PerceptionCodelet(robot, fmap, period=period, offset=stage(1)))
    for name, system in (("camera", camera), ("laser", laser), ("socket", socket),
                         ("battery_level", battery), ("slam", slam), ("feedback", feedback)):
        b.Connect(system.GetOutputPort(name), perception.GetInputPort(name))
    percept = perception.GetOutputPort("percept")

    # Motivational codelets (stage 2) and the Drives memory (passive: read when asked, no stage).
    drives = {}
    drives_memory = add(MemoryContainer("Drives", DRIVE_SLOTS, robot=robot))
    for cls in MOTIVATIONAL_CODELETS:
        rate = period if cls.drive_name in FAST_DRIVES else slow
        codelet = add(cls(robot, params=drive_params(scenario.mind, cls), period=rate, offset=stage(2)))
        b.Connect(perception.GetOutputPort(cls.input_port), codelet.GetInputPort(cls.input_port))
        drives[cls.output_port] = codelet.GetOutputPort(cls.output_port)
        b.Connect(drives[cls.output_port], drives_memory.GetInputPort(f"{cls.drive_name}Drive"))

    # Multistep codelets (stage 3), the passive Plan and PlanRequest containers,
    # ActivityTracking (stage 5).
    plan_memory = add(MemoryContainer("Plan", PLAN_SLOTS, robot=robot))
    request_memory = add(MemoryContainer("PlanRequest", tuple(f"R_{s}" for s in PLAN_SLOTS), robot=robot))
    tracking = add(ActivityTrackingCodelet(robot, period=period, offset=stage(5)))
    s2 = scenario.mind.system2

    def with_system2(cls):
        return replace(cls.memory, system2=s2)
    multistep = {
        "AvoidCollision": add(AvoidCollisionCodelet(
            robot, params=AvoidParams(scenario.mind.security_distance, grid, TRAFFIC, robot, fmap.grid, period,
                                      scenario.time_step),
            period=period, offset=stage(3))),
        "GoToEnergySpot": add(GoToEnergySpotCodelet(robot, fmap, grid, memory=with_system2(GoToEnergySpotCodelet),
                                                    period=slow, offset=stage(3))),
        "ProvideTransportation": add(ProvideTransportationCodelet(
            robot, fmap, grid, memory=with_system2(ProvideTransportationCodelet), period=period, offset=stage(3))),
        "Exploration": add(ExplorationCodelet(robot, fmap, grid, memory=with_system2(ExplorationCodelet),
                                              period=slow, offset=stage(3))),
    }
    for name, codelet in multistep.items():
        for k in range(codelet.num_input_ports()):
            port = codelet.get_input_port(k)
            if port.get_name() == "percept":
                b.Connect(percept, port)
            elif port.get_name() == "plan_progress":
                b.Connect(tracking.GetOutputPort("plan_progress"), port)
            elif port.get_name() in drives:
                b.Connect(drives[port.get_name()], port)
            # global_input: System 2's broadcast, connected below
        b.Connect(codelet.GetOutputPort("plan"), plan_memory.GetInputPort(name))
        b.Connect(codelet.GetOutputPort("plan_request"), request_memory.GetInputPort(f"R_{name}"))
    b.Connect(plan_memory.GetOutputPort("winner"), tracking.GetInputPort("plan"))
    b.Connect(percept, tracking.GetInputPort("percept"))
    executive = tracking.GetOutputPort("executive_plan")

    # Action codelets (stage 6) and the passive Motor Memory containers.
    containers = {name: add(MemoryContainer(name, slots, robot=robot))
                  for name, slots in MOTOR_MEMORY.items()}
    move = add(actions.MoveToLocationCodelet(robot, period=period, offset=stage(6)))
    pick = add(actions.PickCodelet(robot, fmap, period=period, offset=stage(6)))
    place = add(actions.PlaceCodelet(robot, fmap, period=period, offset=stage(6)))
    communication = add(actions.CommunicationCodelet(robot, period=period, offset=stage(6)))
    display = add(actions.DisplayWritingCodelet(robot, offset=stage(6)))
    for codelet, slot, container, out in ((move, "MoveToLocation", "MIR100", "mir100"),
                                          (pick, "Pick", "UR5", "ur5"), (place, "Place", "UR5", "ur5"),
                                          (communication, "Communication", "Socket", "socket"),
                                          (display, "DisplayWriting", "Display", "display")):
        b.Connect(executive, codelet.GetInputPort("executive_plan"))
        if codelet.HasInputPort("percept"):
            b.Connect(percept, codelet.GetInputPort("percept"))
        b.Connect(codelet.GetOutputPort(out), containers[container].GetInputPort(slot))
    b.Connect(drives["consistency_drive"], communication.GetInputPort("consistency_drive"))
    b.Connect(multistep["AvoidCollision"].GetOutputPort("traffic"), communication.GetInputPort("traffic"))
    b.Connect(executive, multistep["AvoidCollision"].GetInputPort("executive_plan"))
    b.Connect(drives["communication_drive"], communication.GetInputPort("communication_drive"))
    b.Connect(drives["self_criticism_drive"], display.GetInputPort("self_criticism_drive"))
    b.Connect(drives_memory.GetOutputPort("winner"), display.GetInputPort("motivation"))

    # Motor codelets (stage 8) -> the robot interface.
    mir100 = add(motor.MIR100MotorCodelet(robot, period=period, offset=stage(8)))
    ur5 = add(motor.UR5MotorCodelet(robot, period=period, offset=stage(8)))
    socket_motor = add(motor.SocketMotorCodelet(robot, period=period, offset=stage(8)))
    display_motor = add(motor.DisplayMotorCodelet(robot, offset=stage(8)))
    for codelet, container in ((mir100, "MIR100"), (ur5, "UR5"), (socket_motor, "Socket"),
                               (display_motor, "Display")):
        b.Connect(containers[container].GetOutputPort("winner"), codelet.GetInputPort("command"))
    b.ExportOutput(mir100.GetOutputPort("move_to_position"), "move_to_position")
    b.ExportOutput(ur5.GetOutputPort("arm_command"), "arm_command")
    b.ExportOutput(socket_motor.GetOutputPort("outbox"), "outbox")
    b.ExportOutput(display_motor.GetOutputPort("display_text"), "display_text")
    # The Feedback codelet ties feedback to commands through the motors' records.
    b.Connect(ur5.GetOutputPort("arm_issued"), feedback.GetInputPort("arm_issued"))
    b.Connect(socket_motor.GetOutputPort("sent"), feedback.GetInputPort("sent"))

    if s2:
        add_system2(b, robot, scenario, index, fmap, grid, percept, request_memory.GetOutputPort("winner"),
                    [c.GetInputPort("global_input") for c in multistep.values() if c.HasInputPort("global_input")])

    monitor = add(MindMonitor(robot))
    b.Connect(drives_memory.GetOutputPort("slots"), monitor.GetInputPort("drive_slots"))
    b.Connect(executive, monitor.GetInputPort("executive_plan"))
    b.ExportOutput(monitor.GetOutputPort("drives"), "mind.drives")
    b.ExportOutput(monitor.GetOutputPort("plan"), "mind.plan")

    diagram = b.Build()
    diagram.set_name(robot)
    return diagram


def add_troca_agent(builder: DiagramBuilder, scenario, index: int, grid: OccupancyGrid) -> Diagram:
    """Add robot `index`'s TROCA agent to `builder` (the factory connects it by port name)."""
    return builder.AddSystem(troca_agent(scenario, index, grid))
