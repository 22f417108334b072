"""The CST memories: MemoryObject, the MAX winner with stable ties, and the MemoryContainer system."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from troca_drake.mind.memory import (
    MemoryContainer,
    MemoryObject,
    container_winner,
    same,
)


def mo(name, evaluation, value=None):
    return MemoryObject(name, value, evaluation)


def test_memory_object_is_a_frozen_value_whose_copy_is_itself():
    m = MemoryObject("plan", ("step", 1), 0.5, 2.0)
    assert copy.deepcopy(m) is m and copy.copy(m) is m
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.evaluation = 1.0
    assert m == MemoryObject("plan", ("step", 1), 0.5, 2.0)


def test_winner_is_the_highest_evaluation():
    slots = (mo("a", 0.2), mo("b", 0.7), mo("c", 0.4))
    assert container_winner(slots).name == "b"


def test_ties_go_to_the_lowest_slot_index_every_time():
    slots = (mo("a", 0.1), mo("b", 0.6), mo("c", 0.6), mo("d", 0.6))
    winners = {container_winner(slots).name for _ in range(50)}
    assert winners == {"b"}
    # Still the lowest index after the others are rewritten with the same evaluation.
    rewritten = (slots[0], slots[1], mo("c", 0.6, "new"), mo("d", 0.6, "newer"))
    assert container_winner(rewritten).name == "b"
    assert container_winner((mo("x", 0.0), mo("y", 0.0))).name == "x"


def test_none_slots_are_skipped_and_all_empty_gives_none():
    assert container_winner((None, mo("b", 0.0), None)).name == "b"
    assert container_winner((None, None)) is None
    assert container_winner(()) is None
    # A MemoryObject whose value is None still competes, as CST's setI(null, eval, name).
    assert container_winner((mo("a", 0.3), mo("b", 0.5, None))).name == "b"


def test_nan_evaluation_ranks_below_every_number():
    assert container_winner((mo("a", math.nan), mo("b", -1.0))).name == "b"
    assert container_winner((mo("a", math.nan),)).name == "a"


def test_same_survives_values_that_cannot_compare():
    assert same((1, "a"), (1, "a"))
    assert not same(np.zeros(2), np.zeros(2))


def test_container_system_ports_and_name():
    c = MemoryContainer("Plan", ["Deliver", "Recharge", "Explore"], robot="robot1")
    assert c.get_name() == "robot1.Plan"
    assert [c.get_input_port(i).get_name() for i in range(c.num_input_ports())] == \
        ["Deliver", "Recharge", "Explore"]
    assert c.HasOutputPort("winner") and c.HasOutputPort("slots")
    with pytest.raises(ValueError):
        MemoryContainer("Bad", ["a", "a"])
    with pytest.raises(ValueError):
        MemoryContainer("Bad", ["winner"])


def test_container_reads_its_slots_when_asked():
    c = MemoryContainer("Motor", ["Avoid", "GoTo", "Dock"])
    ctx = c.CreateDefaultContext()
    # Passive, as CST's: no state and no event, so there is nothing to update.
    assert ctx.num_abstract_states() == 0 and ctx.num_discrete_state_groups() == 0
    assert c.GetOutputPort("winner").Eval(ctx) is None   # every slot empty
    c.GetInputPort("Avoid").FixValue(ctx, mo("Avoid", 0.4, "turn"))
    c.GetInputPort("GoTo").FixValue(ctx, mo("GoTo", 0.8, "go"))
    # "Dock" stays unconnected: it reads as an empty slot.  A write is seen at once.
    assert c.GetOutputPort("winner").Eval(ctx).value == "go"
    assert c.GetOutputPort("slots").Eval(ctx) == (mo("Avoid", 0.4, "turn"), mo("GoTo", 0.8, "go"), None)

    c.GetInputPort("Dock").FixValue(ctx, mo("Dock", 0.8, "dock"))   # ties GoTo: GoTo keeps it
    assert c.GetOutputPort("winner").Eval(ctx).value == "go"
    c.GetInputPort("GoTo").FixValue(ctx, None)                       # the writer releases its slot
    assert c.GetOutputPort("winner").Eval(ctx).value == "dock"
    assert c.GetOutputPort("slots").Eval(ctx)[1] is None


def test_container_rejects_a_slot_that_is_not_a_memory_object():
    c = MemoryContainer("Drives", ["Energy"])
    ctx = c.CreateDefaultContext()
    c.GetInputPort("Energy").FixValue(ctx, 0.5)
    with pytest.raises(TypeError, match="Energy"):
        c.GetOutputPort("winner").Eval(ctx)


def test_container_in_a_simulator():
    c = MemoryContainer("Plan", ["a", "b"])
    sim = Simulator(c)
    ctx = sim.get_mutable_context()
    c.GetInputPort("a").FixValue(ctx, mo("a", 0.2))
    c.GetInputPort("b").FixValue(ctx, mo("b", 0.3))
    sim.AdvanceTo(0.1)
    assert c.GetOutputPort("winner").Eval(ctx).name == "b"
    assert sim.get_num_unrestricted_updates() == 0 and sim.get_num_steps_taken() == 1
    c.GetInputPort("b").FixValue(ctx, None)       # between steps: read at once
    assert c.GetOutputPort("winner").Eval(ctx).name == "a"
