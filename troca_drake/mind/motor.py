"""The Motor codelets (paper 4.1.3, Fig. 8): Motor Memory -> robot-interface commands.

Each reads the winner of its Motor Memory container (MECA: "the input of a
motor codelet is a MemoryContainer named with the motor id") and drives one
robot-interface input.  A released container (no winner) leaves the last
command in place: commands are edge-triggered by request id, so holding the
last one never repeats an action.

=============  =================  ======================================================
codelet        container winner   outputs (robot interface, plus what Feedback needs)
=============  =================  ======================================================
MIR100Motor    MoveToPosition     move_to_position
UR5Motor       ArmRequest         arm_command, arm_issued (recent ArmIssued)
SocketMotor    OutgoingMessages   outbox (Window of Message, increasing msg_id),
                                  sent (recent (key, msg_id))
DisplayMotor   DisplayText        display_text
=============  =================  ======================================================
"""

from __future__ import annotations


from troca_drake import messages as msgs
from troca_drake.interfaces import DisplayText, MoveToPosition, PickCommand, value_type
from troca_drake.messages import Window
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memories import ArmIssued, OutgoingMessage
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.plans import SYSTEM1_PERIOD

OUTBOX_CAPACITY = 32      # the network takes every msg_id above the last it took
SENT_WINDOW = 64
ISSUED_WINDOW = 8


def winner(inputs: dict, key: str = "command"):
    mo = inputs.get(key)
    return mo.value if isinstance(mo, MemoryObject) else None


def mir100_proc(inputs: dict, memory, params):
    cmd = winner(inputs)
    if not isinstance(cmd, MoveToPosition):
        return {}, memory
    return {"move_to_position": cmd}, memory


class MIR100MotorCodelet(Codelet):
    """Paper 4.1.3: calls the moveToPosition service of the MiR100 base."""

    inputs = {"command": MemoryObject}
    outputs = {"move_to_position": None}
    period = SYSTEM1_PERIOD
    proc = staticmethod(mir100_proc)


def ur5_proc(inputs: dict, issued: tuple, params):
    request = winner(inputs)
    if request is None or not hasattr(request, "command"):
        return {}, issued
    cmd = request.command
    if not any(i.request_id == cmd.request_id for i in issued):
        action = "pick" if isinstance(cmd, PickCommand) else "place"
        issued = (issued + (ArmIssued(cmd.request_id, action, cmd.slot, request.tag),))[-ISSUED_WINDOW:]
    return {"arm_command": cmd, "arm_issued": issued}, issued


class UR5MotorCodelet(Codelet):
    """Paper 4.1.3: calls pickCommand(pose, slot) / placeCommand(pose, slot) of the UR5."""

    inputs = {"command": MemoryObject}
    outputs = {"arm_command": None, "arm_issued": ()}
    memory = ()
    period = SYSTEM1_PERIOD
    proc = staticmethod(ur5_proc)


@value_type
class SocketMotorMemory:
    next_msg_id: int = 1
    sent: tuple = ()              # (key, msg_id), newest last
    outbox: Window = Window()


def socket_motor_proc(inputs: dict, memory: SocketMotorMemory, robot: str):
    outgoing = winner(inputs)
    if not isinstance(outgoing, tuple):
        return {}, memory
    sent_keys = {k for k, _ in memory.sent}
    new = []
    next_id, sent = memory.next_msg_id, memory.sent
    for m in outgoing:
        if not isinstance(m, OutgoingMessage) or m.key in sent_keys:
            continue
        try:
            message = msgs.make(m.kind, robot, m.recipient, next_id, float(inputs.get("time", 0.0)),
                                **dict(m.fields))
        except (TypeError, ValueError, KeyError):
            message = None
        if message is None or msgs.validate(message) is not None:
            continue      # a malformed intent is dropped, never sent half-made (and uses no msg_id)
        new.append(message)
        sent = (sent + ((m.key, next_id),))[-SENT_WINDOW:]
        sent_keys.add(m.key)
        next_id += 1
    if not new:
        return {}, memory
    outbox = msgs.append_window(memory.outbox, new, OUTBOX_CAPACITY)
    memory = SocketMotorMemory(next_id, sent, outbox)
    return {"outbox": outbox, "sent": sent}, memory


class SocketMotorCodelet(Codelet):
    """Paper 4.1.3: sends the Communication codelet's messages on the robot's socket."""

    inputs = {"command": MemoryObject}
    outputs = {"outbox": Window(), "sent": ()}
    memory = SocketMotorMemory()
    clock = True
    period = SYSTEM1_PERIOD
    proc = staticmethod(socket_motor_proc)

    def __init__(self, robot: str, **kwargs):
        super().__init__(robot, params=robot, **kwargs)


def display_motor_proc(inputs: dict, memory, params):
    text = winner(inputs)
    if not isinstance(text, DisplayText):
        return {}, memory
    return {"display_text": text}, memory


class DisplayMotorCodelet(Codelet):
    """Paper 4.1.3: writes the robot's display."""

    inputs = {"command": MemoryObject}
    outputs = {"display_text": DisplayText()}
    period = 1.0
    proc = staticmethod(display_motor_proc)


MOTOR_CODELETS = (MIR100MotorCodelet, UR5MotorCodelet, SocketMotorCodelet, DisplayMotorCodelet)
