"""The motor codelets (paper 4.1.3): Motor Memory winners -> robot-interface commands."""

from __future__ import annotations

import pytest

from troca_drake import messages as msgs
from troca_drake.interfaces import DisplayText, MoveToPosition, PickCommand, PlaceCommand, pose7_from_xyz_yaw
from troca_drake.messages import GM, Window
from troca_drake.mind import motor as mt
from troca_drake.mind.actions import ArmRequest
from troca_drake.mind.memories import ArmIssued, OutgoingMessage
from troca_drake.mind.memory import MemoryObject

ROBOT = "troca_1"
POSE = pose7_from_xyz_yaw(0.8, 0.0, 0.62, 0.0)


def cmd(value, evaluation=0.8):
    return MemoryObject("winner", value, evaluation)


def run_once(system, inputs: dict, t: float = 0.0, ctx=None):
    ctx = ctx or system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(ctx, value)
    ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)
    return ctx


# ---- MIR100 -------------------------------------------------------------------------------------


def test_mir100_proc_forwards_a_move_and_keeps_the_last_when_released():
    move = MoveToPosition(65, 1.0, 2.0, 0.5)
    assert mt.mir100_proc({"command": cmd(move)}, None, None) == ({"move_to_position": move}, None)
    assert mt.mir100_proc({"command": None}, None, None) == ({}, None)
    assert mt.mir100_proc({"command": cmd("junk")}, None, None) == ({}, None)


def test_mir100_motor_codelet_as_a_leaf_system():
    c = mt.MIR100MotorCodelet(ROBOT)
    move = MoveToPosition(66, 0.0, 0.0, 0.0, hold=True)
    ctx = run_once(c, {"command": cmd(move)}, t=0.1)
    assert c.GetOutputPort("move_to_position").Eval(ctx) == move
    run_once(c, {"command": cmd(None)}, t=0.2, ctx=ctx)
    assert c.GetOutputPort("move_to_position").Eval(ctx) == move


# ---- UR5 ------------------------------------------------------------------------------------------


def test_ur5_proc_sends_the_arm_command_and_records_it_once():
    pick = ArmRequest(PickCommand(70, POSE, 2), 200)
    out, issued = mt.ur5_proc({"command": cmd(pick)}, (), None)
    assert out == {"arm_command": pick.command, "arm_issued": (ArmIssued(70, "pick", 2, 200),)}
    out, issued = mt.ur5_proc({"command": cmd(pick)}, issued, None)
    assert issued == (ArmIssued(70, "pick", 2, 200),)                # the same command: recorded once
    place = ArmRequest(PlaceCommand(71, 2, POSE), 200)
    out, issued = mt.ur5_proc({"command": cmd(place)}, issued, None)
    assert out["arm_command"] == place.command
    assert issued == (ArmIssued(70, "pick", 2, 200), ArmIssued(71, "place", 2, 200))
    assert mt.ur5_proc({"command": None}, issued, None) == ({}, issued)


def test_ur5_records_are_bounded():
    issued = ()
    for k in range(mt.ISSUED_WINDOW + 3):
        _, issued = mt.ur5_proc({"command": cmd(ArmRequest(PickCommand(k + 1, POSE, 0), 200))}, issued, None)
    assert len(issued) == mt.ISSUED_WINDOW and issued[-1].request_id == mt.ISSUED_WINDOW + 3


def test_ur5_motor_codelet_as_a_leaf_system():
    c = mt.UR5MotorCodelet(ROBOT)
    pick = ArmRequest(PickCommand(80, POSE, 1), 201)
    ctx = run_once(c, {"command": cmd(pick)}, t=0.1)
    assert c.GetOutputPort("arm_command").Eval(ctx) == pick.command
    assert c.GetOutputPort("arm_issued").Eval(ctx) == (ArmIssued(80, "pick", 1, 201),)


# ---- Socket ---------------------------------------------------------------------------------------


STATUS = OutgoingMessage("status..1", "status", GM, (("x", 1.0), ("y", 2.0), ("theta", 0.0), ("battery", 0.5),
                                                    ("task", 0)))
QUERY = OutgoingMessage("requests_query..2", "requests_query", GM)
CLAIM = OutgoingMessage("claim.8.130", "claim", GM, (("request_id", 8),))


def socket_motor(outgoing, memory=mt.SocketMotorMemory(), t=1.0):
    return mt.socket_motor_proc({"command": cmd(tuple(outgoing)), "time": t}, memory, ROBOT)


def test_socket_motor_gives_increasing_msg_ids_and_sends_each_key_once():
    out, memory = socket_motor([STATUS, QUERY])
    outbox = out["outbox"]
    assert isinstance(outbox, Window)
    assert [m.msg_id for m in outbox] == [1, 2]
    assert [m.kind for m in outbox] == ["status", "requests_query"]
    assert all(m.sender == ROBOT and m.recipient == GM and m.sent_at == 1.0 for m in outbox)
    assert all(msgs.validate(m) is None for m in outbox)
    assert out["sent"] == (("status..1", 1), ("requests_query..2", 2))
    # the same intents again: nothing is resent
    assert socket_motor([STATUS, QUERY], memory, t=1.1) == ({}, memory)
    out, memory = socket_motor([STATUS, QUERY, CLAIM], memory, t=1.2)
    assert [m.msg_id for m in out["outbox"]] == [1, 2, 3]
    assert out["outbox"][-1].kind == "claim" and out["outbox"][-1].get("request_id") == 8
    assert out["sent"][-1] == ("claim.8.130", 3)


@pytest.mark.parametrize("bad", [
    OutgoingMessage("bogus..3", "no_such_kind", GM),                                  # unknown kind
    OutgoingMessage("claim.8.131", "claim", GM, (("request_id", 8), ("colour", "red"))),   # unknown field
    OutgoingMessage("claim.8.132", "claim", GM, (("request_id", "eight"),)),          # wrong type
    OutgoingMessage("claim.8.133", "claim", GM, ()),                                   # a required field missing
    OutgoingMessage("status..4", "status", GM, (("x", 1.0), ("y", 2.0), ("theta", 0.0), ("battery", 1.5),
                                                ("task", 0))),                         # out of range
])
def test_socket_motor_drops_an_invalid_intent_without_raising(bad):
    out, memory = socket_motor([STATUS, bad, CLAIM])
    outbox = out["outbox"]
    problems = [msgs.validate(m) for m in outbox]
    assert problems == [None] * len(outbox), problems
    assert [m.kind for m in outbox] == ["status", "claim"]
    assert [m.msg_id for m in outbox] == [1, 2]
    assert bad.key not in dict(out["sent"])


def test_socket_motor_ignores_what_is_not_a_message_intent():
    out, memory = socket_motor([STATUS, "junk", None])
    assert [m.kind for m in out["outbox"]] == ["status"]
    assert mt.socket_motor_proc({"command": None, "time": 0.0}, memory, ROBOT) == ({}, memory)


def test_socket_motor_codelet_as_a_leaf_system():
    c = mt.SocketMotorCodelet(ROBOT)
    ctx = run_once(c, {"command": cmd((STATUS, CLAIM))}, t=0.3)
    outbox = c.GetOutputPort("outbox").Eval(ctx)
    assert [(m.msg_id, m.kind) for m in outbox] == [(1, "status"), (2, "claim")]
    assert outbox[0].sent_at == pytest.approx(0.3)
    assert c.GetOutputPort("sent").Eval(ctx) == (("status..1", 1), ("claim.8.130", 2))


# ---- Display ----------------------------------------------------------------------------------------


def test_display_motor_proc():
    text = DisplayText(("robot troca_1", "doing: idle"))
    assert mt.display_motor_proc({"command": cmd(text)}, None, None) == ({"display_text": text}, None)
    assert mt.display_motor_proc({"command": None}, None, None) == ({}, None)


def test_display_motor_codelet_as_a_leaf_system():
    c = mt.DisplayMotorCodelet(ROBOT)
    ctx = c.CreateDefaultContext()
    assert c.GetOutputPort("display_text").Eval(ctx) == DisplayText()
    text = DisplayText(("robot troca_1",))
    run_once(c, {"command": cmd(text, 1.0)}, t=1.0, ctx=ctx)
    assert c.GetOutputPort("display_text").Eval(ctx) == text
