"""CST memories for the TROCA mind: the MemoryObject value and the MemoryContainer system.

A ``MemoryObject`` is CST's ``(name, I, evaluation, timestamp)`` as a frozen
value, so it can sit in a Drake context and travel on ports.  Its ``value`` must
be immutable too (numbers, strings, tuples, ``value_type`` instances).

A ``MemoryContainer`` is CST's container under its default policy, MAX: one
named slot per writer (MECA's ``setI(info, evaluation, writerId)`` idiom, one
slot per codelet), and ``getI()`` is the slot with the highest evaluation.
That is MECA's dynamic subsumption.  The Plan container, the Motor memory
containers and the Drives memory are such systems.

Ties.  CST breaks a MAX tie at random and keeps the choice until the next
write.  Here the tie goes to the *lowest slot index*, always: the same
deterministic, stable choice on every evaluation, whatever writes happen.

Empty slots.  A slot holding ``None`` (nothing written yet, the writer
released it, or the input port is not connected) takes no part.  A
``MemoryObject`` whose ``value`` is None still competes, as CST's
``setI(null, eval, name)`` does; a writer that wants out writes None itself.
A NaN evaluation ranks below every number.

Ports of ``MemoryContainer(name, slot_names)``:

============  ======  ========================================================
port          kind    value
============  ======  ========================================================
<slot name>   input   ``MemoryObject`` or None, one port per writer, in order
winner        output  the winning ``MemoryObject``, or None when all are empty
slots         output  tuple of every slot's current value, in slot order
============  ======  ========================================================

A container is passive, as CST's is: it has no thread and no timer, and
``getI()`` reads the slots when asked.  So it has no state and no event; both
outputs are computed from the slot inputs alone (Drake caches them until a
writer's output changes).  A reader sees a write at once, with no period of
latency and no cost between writes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from troca_drake.interfaces import abstract_value, value_type
from troca_drake.leaf import LeafSystem, eval_or
from troca_drake.messages import Window


@value_type
class MemoryObject:
    """CST's MemoryObject: `value` is CST's I; `timestamp` is the simulated time (s) of its last write."""

    name: str
    value: object = None
    evaluation: float = 0.0
    timestamp: float = 0.0


def same(a, b) -> bool:
    """True when two context values are equal; values that cannot say (numpy arrays) count as different."""
    if a is b:
        return True
    try:
        return bool(a == b)
    except (ValueError, TypeError):
        return False


def _rank(evaluation: float) -> float:
    e = float(evaluation)
    return -math.inf if math.isnan(e) else e


def container_winner(slots: Sequence[MemoryObject | None]) -> MemoryObject | None:
    """CST MAX policy: the slot with the highest evaluation, ties to the lowest index; None slots skipped."""
    best, best_rank = None, -math.inf
    for slot in slots:
        if slot is None:
            continue
        rank = _rank(slot.evaluation)
        if best is None or rank > best_rank:   # strict: an equal later slot never displaces
            best, best_rank = slot, rank
    return best


class MemoryContainer(LeafSystem):
    """A CST MemoryContainer (policy MAX) with one input slot per writer (see module doc).

    `name` becomes the system name, prefixed by `robot` when given
    (``"robot1.Plan"``).  Stateless and event-free: ``winner`` and ``slots``
    are computed from the slot inputs whenever a reader evaluates them.
    """

    def __init__(self, name: str, slot_names: Sequence[str], robot: str | None = None):
        super().__init__()
        slot_names = tuple(slot_names)
        if not slot_names:
            raise ValueError(f"MemoryContainer {name!r} needs at least one slot")
        if len(set(slot_names)) != len(slot_names):
            raise ValueError(f"MemoryContainer {name!r}: duplicate slot names in {slot_names}")
        if reserved := {"winner", "slots"} & set(slot_names):
            raise ValueError(f"MemoryContainer {name!r}: slot names {sorted(reserved)} are reserved")
        self.set_name(f"{robot}.{name}" if robot else name)
        self.slot_names = slot_names
        self._inputs = tuple(self.DeclareAbstractInputPort(s, abstract_value(None)) for s in slot_names)
        inputs = {port.ticket() for port in self._inputs}
        self._slots = self.DeclareAbstractOutputPort("slots", lambda: abstract_value(Window((None,) * len(slot_names))),
                                                     self._calc_slots, prerequisites_of_calc=inputs)
        self.DeclareAbstractOutputPort("winner", lambda: abstract_value(None), self._calc_winner,
                                       prerequisites_of_calc={self._slots.cache_entry().ticket()})

    def read_slots(self, context) -> tuple[MemoryObject | None, ...]:
        """The values now on the slot inputs; an unconnected slot reads None."""
        values = []
        for name, port in zip(self.slot_names, self._inputs):
            value = eval_or(port, context)
            if value is not None and not isinstance(value, MemoryObject):
                raise TypeError(f"{self.get_name()}: slot {name!r} holds {type(value).__name__}, "
                                f"not a MemoryObject or None")
            values.append(value)
        return Window(values)    # shared, not deep-copied, by Drake's cache

    def _calc_slots(self, context, output):
        output.set_value(self.read_slots(context))

    def _calc_winner(self, context, output):
        output.set_value(container_winner(self._slots.Eval(context)))
