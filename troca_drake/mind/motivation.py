"""The motivational subsystem: MECA's drive formula and the paper's 8 motivational codelets.

Paper 4.1.4 and Fig. 9.  Each motivational codelet turns one need into a drive,
the measure of that need's dissatisfaction.  It does so in two steps:

1. A pure *simple activation* ``a`` in [0, 1] of a small input value, monotonic
   in that input.  The Perception codelet puts out one such input per drive,
   derived from the Percept.
2. MECA's formula (CST ``MotivationalCodelet.verifingUrgencyThreshold``), with the
   emotional distortion ``e``:

   - if ``min(1, a + e) >= urgency_threshold``, the drive is ``0.5 + priority`` and urgent;
   - otherwise it is ``(a + e) / 2`` and not urgent.

   The result is clamped to [0, 1].  An urgent drive therefore outranks every
   non-urgent one (which stays below 0.5), and among urgent drives the priority
   decides.  MECA's ``level`` never enters the formula and is left out.

Every codelet writes a ``MemoryObject("<Name>Drive", Drive(...), evaluation=activation)``,
as MECA's output MO ``id + "Drive"``, so the drives can feed a ``MemoryContainer``
(the Drives memory, ``drives_memory``) and behaviour codelets can average the
evaluations.  An input that reads None leaves the drive as it was (CST disables
a codelet whose memory is missing).  No Emotional codelet exists (MECA never
mounts one), so ``e`` is 0 unless a subclass declares an ``emotional_distortion``
input (a float or a size-1 vector).

Defaults.  Urgency threshold 1.0 means "urgent exactly when the need is at its
worst", so the crossing sits at a named input value; ``NEVER_URGENT`` (inf)
means the drive only ever competes through ``a / 2``.

==================  ====================  =====================================  ========  ===========
codelet             input port, value     simple activation (units)              priority  urgent when
==================  ====================  =====================================  ========  ===========
HumanCare           humans                1 at <= 1.0 m, 0 at >= 3.0 m            0.50     human <= 1.0 m
DangerAvoidance     obstacle              1 at <= 0.4 m, 0 at >= 1.5 m            0.45     obstacle <= 0.4 m
Energy              battery               1 at <= 20 %, 0 at >= 60 %              0.40     battery <= 20 %
Transportation      transport_requests    n / (n + 1)                            0.30     n >= 1
Communication       messages              n / (n + 1)                            0.25     never
Consistency         inventory             n / (n + 1), n = all three kinds       0.20     never
Curiosity           exploration           1 - (1 - unknown)(1 - age / 600 s)     0.15     never
SelfCriticism       performance           mean/target: 0 at <= 1, 1 at >= 2      0.10     never
==================  ====================  =====================================  ========  ===========

The table's order (by priority) is the order of ``MOTIVATIONAL_CODELETS`` and of
the Drives memory's slots, so an evaluation tie goes to the higher priority.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from troca_drake.interfaces import value_type
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memory import MemoryContainer, MemoryObject

NEVER_URGENT = math.inf


# ---- the drive formula ------------------------------------------------------------

def drive_activation(simple_activation: float, priority: float, urgency_threshold: float,
                     emotional_distortion: float = 0.0) -> tuple[float, bool]:
    """MECA's drive: (activation in [0, 1], urgent), exactly as CST computes it (see module doc)."""
    a = float(simple_activation) + float(emotional_distortion)
    if min(1.0, a) >= urgency_threshold:
        activation, urgent = 0.5 + priority, True
    else:
        activation, urgent = a / 2.0, False
    return min(1.0, max(0.0, activation)), urgent


@value_type
class Drive:
    """A drive as MECA's Drive object: which need, how strong (0..1), and whether it is urgent."""

    name: str
    activation: float = 0.0
    urgent: bool = False


@value_type
class DriveParams:
    """MECA's priority (> 0; 0.5 + priority is the urgent activation) and urgency threshold on a + e."""

    priority: float
    urgency_threshold: float = NEVER_URGENT

    def __post_init__(self):
        if not self.priority > 0:
            raise ValueError(f"drive priority must be > 0 (MECA), got {self.priority}")
        if not self.urgency_threshold > 0:
            raise ValueError(f"urgency threshold must be > 0, got {self.urgency_threshold}")


@value_type
class MotivationalParams:
    """A motivational codelet's params: the drive formula's and its simple activation's own."""

    drive: DriveParams
    shape: object = None


def drive_memory(name: str, activation: float = 0.0, urgent: bool = False) -> MemoryObject:
    """The MemoryObject a motivational codelet writes: "<name>Drive", evaluation = activation."""
    return MemoryObject(f"{name}Drive", Drive(name, activation, urgent), activation)


def motivational_proc(drive_name: str, input_port: str, output_port: str,
                      simple: Callable[[object, object], float]):
    """The proc of a motivational codelet: simple activation, then the drive formula."""

    def proc(inputs: dict, memory, params: MotivationalParams):
        value = inputs.get(input_port)
        if value is None:
            return {}, memory
        a = simple(value, params.shape)
        e = inputs.get("emotional_distortion")
        e = 0.0 if e is None else float(np.ravel(e)[0])
        activation, urgent = drive_activation(a, params.drive.priority,
                                              params.drive.urgency_threshold, e)
        return {output_port: drive_memory(drive_name, activation, urgent)}, memory

    proc.__name__ = proc.__qualname__ = f"{drive_name.lower()}_proc"
    return proc


# ---- shapes of the simple activations ---------------------------------------------

def ramp(x: float, zero_at: float, one_at: float) -> float:
    """Linear from 0 at `zero_at` to 1 at `one_at`, clamped (either direction); NaN reads 0."""
    if zero_at == one_at:
        raise ValueError(f"ramp needs two distinct ends, got {zero_at} twice")
    x = float(x)
    if math.isnan(x):
        return 0.0
    t = (x - zero_at) / (one_at - zero_at)
    return min(1.0, max(0.0, t))


def saturating(n: float, half: float) -> float:
    """n / (n + half) for n >= 0: 0 at none, 1/2 at `half`, approaching 1; negative counts read 0."""
    n = max(0.0, float(n))
    return n / (n + half) if n > 0 else 0.0


# ---- Energy ------------------------------------------------------------------------

@value_type
class EnergyInput:
    """The battery topic: state of charge, 0..1 (the paper's percentage / 100)."""

    battery: float


@value_type
class EnergyShape:
    satisfied_level: float = 0.6   # state of charge at and above which there is no need
    urgent_level: float = 0.2      # at and below: simple activation 1 (urgent by default)


def energy_simple_activation(x: EnergyInput, shape: EnergyShape = EnergyShape()) -> float:
    """Low battery -> high need: 0 at the satisfied level, 1 at the urgent level."""
    return ramp(x.battery, shape.satisfied_level, shape.urgent_level)


# ---- Danger avoidance ----------------------------------------------------------------

@value_type
class DangerInput:
    """Laser free distance along the velocity direction, m (inf when clear or standing still)."""

    distance: float


@value_type
class DangerShape:
    safe_distance: float = 1.5       # m, at and beyond: no danger
    imminent_distance: float = 0.4   # m, at and below: imminent collision, simple activation 1


def danger_simple_activation(x: DangerInput, shape: DangerShape = DangerShape()) -> float:
    """Closer obstacle along the motion -> higher drive; maximum at an imminent collision."""
    return ramp(x.distance, shape.safe_distance, shape.imminent_distance)


# ---- Transportation --------------------------------------------------------------------

@value_type
class TransportationInput:
    """Open transportation requests the General Manager reports (count)."""

    open_requests: int


@value_type
class TransportationShape:
    half_saturation: float = 1.0   # requests at which the simple activation is 1/2 (urgent)


def transportation_simple_activation(x: TransportationInput,
                                     shape: TransportationShape = TransportationShape()) -> float:
    """More open requests -> higher drive, saturating below 1."""
    return saturating(x.open_requests, shape.half_saturation)


# ---- Curiosity -----------------------------------------------------------------------

@value_type
class CuriosityInput:
    """Map incompleteness and staleness of the robot's visits."""

    unknown_fraction: float     # 0..1 of the map still unexplored
    oldest_visit_age: float     # s since the least recently visited region was last visited


@value_type
class CuriosityShape:
    stale_after: float = 600.0   # s, a region unvisited this long adds full curiosity


def curiosity_simple_activation(x: CuriosityInput, shape: CuriosityShape = CuriosityShape()) -> float:
    """Either reason raises curiosity: 1 - (1 - unknown)(1 - staleness), staleness = age / stale_after."""
    unknown = ramp(x.unknown_fraction, 0.0, 1.0)
    stale = ramp(x.oldest_visit_age, 0.0, shape.stale_after)
    return 1.0 - (1.0 - unknown) * (1.0 - stale)


# ---- Consistency ---------------------------------------------------------------------

@value_type
class ConsistencyInput:
    """Counts of the paper's three inventory discrepancies, from tags seen against the GM's inventory."""

    missing_package: int = 0      # a location that should hold a package is empty
    wrong_package: int = 0        # a location holds another package than the expected one
    unexpected_package: int = 0   # a location that should be empty holds a package

    @property
    def total(self) -> int:
        return self.missing_package + self.wrong_package + self.unexpected_package


@value_type
class ConsistencyShape:
    half_saturation: float = 1.0   # discrepancies at which the simple activation is 1/2


def consistency_simple_activation(x: ConsistencyInput,
                                  shape: ConsistencyShape = ConsistencyShape()) -> float:
    """Any discrepancy raises the drive; more raise it further, saturating below 1."""
    return saturating(x.total, shape.half_saturation)


# ---- Human care ----------------------------------------------------------------------

@value_type
class HumanCareInput:
    """Distance to the closest human the robot perceives, m (inf when none)."""

    closest_human_distance: float


@value_type
class HumanCareShape:
    awareness_distance: float = 3.0   # m, at and beyond: no concern
    security_distance: float = 1.0    # m, at and below: simple activation 1 (stop and wait)


def human_care_simple_activation(x: HumanCareInput, shape: HumanCareShape = HumanCareShape()) -> float:
    """Closer human -> higher drive; 1 (urgent by default) within the security distance."""
    return ramp(x.closest_human_distance, shape.awareness_distance, shape.security_distance)


# ---- Communication -------------------------------------------------------------------

@value_type
class CommunicationInput:
    """Received messages that still need an answer (count)."""

    pending_replies: int


@value_type
class CommunicationShape:
    half_saturation: float = 1.0


def communication_simple_activation(x: CommunicationInput,
                                    shape: CommunicationShape = CommunicationShape()) -> float:
    """0 with nothing to answer, rising with the number of messages awaiting a reply."""
    return saturating(x.pending_replies, shape.half_saturation)


# ---- Self-criticism ------------------------------------------------------------------

@value_type
class SelfCriticismInput:
    """The robot's own performance: mean time to attend a request, s, over `attended` requests."""

    mean_attend_time: float
    attended: int = 1


@value_type
class SelfCriticismShape:
    target_attend_time: float = 120.0   # s, at or under target: satisfied
    worst_ratio: float = 2.0            # mean / target at which the simple activation is 1


def self_criticism_simple_activation(x: SelfCriticismInput,
                                     shape: SelfCriticismShape = SelfCriticismShape()) -> float:
    """Slower than the target -> higher drive; nothing attended yet -> 0."""
    if x.attended <= 0:
        return 0.0
    return ramp(x.mean_attend_time / shape.target_attend_time, 1.0, shape.worst_ratio)


# ---- the codelets --------------------------------------------------------------------

class MotivationalCodelet(Codelet):
    """Base of the 8 codelets: `input_port` and `output_port` name the ports, `drive_name` the drive."""

    drive_name: str = ""
    input_port: str = ""
    output_port: str = ""


class HumanCareMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Human Care drive, following the distance to the closest human."""

    drive_name, input_port, output_port = "HumanCare", "humans", "human_care_drive"
    inputs = {input_port: HumanCareInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.5, 1.0), HumanCareShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port, human_care_simple_activation))


class DangerAvoidanceMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Danger Avoidance drive, from the laser distance along the velocity."""

    drive_name, input_port, output_port = "DangerAvoidance", "obstacle", "danger_avoidance_drive"
    inputs = {input_port: DangerInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.45, 1.0), DangerShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port, danger_simple_activation))


class EnergyMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Energy drive, low while the battery suffices, urgent when too low."""

    drive_name, input_port, output_port = "Energy", "battery", "energy_drive"
    inputs = {input_port: EnergyInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.4, 1.0), EnergyShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port, energy_simple_activation))


class TransportationMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Transportation drive, from the GM's open requests."""

    drive_name, input_port, output_port = "Transportation", "transport_requests", "transportation_drive"
    inputs = {input_port: TransportationInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.3, 0.5), TransportationShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port,
                                          transportation_simple_activation))


class CommunicationMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Communication drive, 0 unless a received message needs an answer."""

    drive_name, input_port, output_port = "Communication", "messages", "communication_drive"
    inputs = {input_port: CommunicationInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.25), CommunicationShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port,
                                          communication_simple_activation))


class ConsistencyMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Consistency drive, from the three kinds of inventory discrepancy."""

    drive_name, input_port, output_port = "Consistency", "inventory", "consistency_drive"
    inputs = {input_port: ConsistencyInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.2), ConsistencyShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port,
                                          consistency_simple_activation))


class CuriosityMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Curiosity drive, from map incompleteness and stale regions."""

    drive_name, input_port, output_port = "Curiosity", "exploration", "curiosity_drive"
    inputs = {input_port: CuriosityInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.15), CuriosityShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port, curiosity_simple_activation))


class SelfCriticismMotivationalCodelet(MotivationalCodelet):
    """Paper 4.1.4: the Self-Criticism drive, from the robot's own attend times against a target."""

    drive_name, input_port, output_port = "SelfCriticism", "performance", "self_criticism_drive"
    inputs = {input_port: SelfCriticismInput}
    outputs = {output_port: drive_memory(drive_name)}
    params = MotivationalParams(DriveParams(0.1), SelfCriticismShape())
    proc = staticmethod(motivational_proc(drive_name, input_port, output_port,
                                          self_criticism_simple_activation))


MOTIVATIONAL_CODELETS: tuple[type[MotivationalCodelet], ...] = (
    HumanCareMotivationalCodelet, DangerAvoidanceMotivationalCodelet, EnergyMotivationalCodelet,
    TransportationMotivationalCodelet, CommunicationMotivationalCodelet,
    ConsistencyMotivationalCodelet, CuriosityMotivationalCodelet, SelfCriticismMotivationalCodelet)

# The Drives memory's slots: the MemoryObject names, in priority order.
DRIVE_SLOTS: tuple[str, ...] = tuple(f"{c.drive_name}Drive" for c in MOTIVATIONAL_CODELETS)


def motivational_codelets(robot: str, **kwargs) -> list[MotivationalCodelet]:
    """One instance of each of the 8 codelets for `robot`; kwargs (period, ...) go to every one."""
    return [cls(robot, **kwargs) for cls in MOTIVATIONAL_CODELETS]


def drives_memory(robot: str) -> MemoryContainer:
    """The Drives memory: a MemoryContainer with one slot per drive; its winner is the strongest drive."""
    return MemoryContainer("Drives", DRIVE_SLOTS, robot=robot)
