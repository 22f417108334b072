"""The codelet shell: a CST codelet as a pure `proc` inside a thin LeafSystem.

A codelet is declared, not programmed against Drake::

    class EnergyMotivationalCodelet(Codelet):
        inputs = {"battery": EnergyInput}          # abstract input (a type or a model value)
        outputs = {"energy_drive": initial_value}   # one abstract state + output port each
        memory = None                               # the codelet's own memory, initial value
        params = EnergyParams()                     # constant, handed to proc and activation
        period = 0.3                                # s, CST's timeStep (the default)
        threshold = 0.0                             # CST's default: activation 0 still runs
        proc = staticmethod(energy_proc)            # (inputs, memory, params) -> (outputs, memory)
        activation = staticmethod(energy_activation)  # (inputs, memory, params) -> float; default 1.0

or, without a subclass, ``Codelet("robot1", name="Energy", inputs=..., outputs=..., proc=...)``:
every class attribute can also be given to the constructor.

Contract of the shell:

- One input port per ``inputs`` entry, in order.  An int model (e.g. ``{"battery": 1}``)
  declares a vector port of that size, and proc gets a read-only numpy array;
  a str model (e.g. ``{"aruco_json": ""}``) declares a ``Value[str]`` port;
  anything else declares an abstract port and proc gets the Python value.  An
  input port with no value (not connected, not fixed) reads None.
- ``inputs["time"]`` is the context time when ``clock = True`` (no port).
- One abstract state per ``outputs`` entry, initialised to the given value, and an
  output port of the same name made by ``DeclareStateOutputPort``: outputs lag
  the inputs by one period.  A vector output port ``activation`` [0..1] carries
  the activation of the last cycle (for a consciousness codelet).
- One periodic unrestricted update every ``period`` s from ``offset`` (0): read the
  inputs, compute the activation (clamped to [0, 1]), and when
  ``activation >= threshold`` run ``proc``.  proc returns the outputs it writes
  (a subset is fine) and the new memory.  Only values that changed are written.
  A ``MemoryObject`` output is stamped with the context time when it changes (CST's
  setI stamps the write time; here a rewrite of an equal value keeps its stamp).
- The inputs of the first cycle that changes nothing are kept; while the inputs equal
  them (and nothing changed since), the cycle is skipped: proc and activation are pure,
  so it would change nothing again.  Set ``skip_unchanged = False`` for inputs that
  cannot be compared cheaply.
- A cycle that writes no state returns ``leaf.NOTHING``: Drake then applies nothing, and
  what reads the codelet's outputs keeps its cached values.
- The system is named ``<robot>.<CodeletName>`` (the class name unless ``codelet_name``).

``codelet_cycle`` is that cycle as a pure function, so the gating can be tested
without Drake.  Values in outputs and memory must be immutable (``value_type``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue

from troca_drake.interfaces import abstract_value, replace
from troca_drake.leaf import NOTHING, LeafSystem, eval_or
from troca_drake.messages import Window
from troca_drake.mind.memory import MemoryObject, same

DEFAULT_PERIOD = 0.3   # s, CST's Codelet.timeStep (300 ms)

Proc = Callable[[dict, Any, Any], tuple[dict, Any]]
Activation = Callable[[dict, Any, Any], float]

_UNSET = object()


def always_active(inputs: dict, memory, params) -> float:
    """The default activation: 1.0, so proc runs every cycle whatever the threshold."""
    return 1.0


def clamp_activation(value: float) -> float:
    """CST keeps activations in [0, 1] (it clamps an out-of-range value); NaN is an error."""
    value = float(value)
    if math.isnan(value):
        raise ValueError("codelet activation is NaN")
    return min(1.0, max(0.0, value))


def codelet_cycle(proc: Proc, activation: Activation, threshold: float, inputs: dict, memory,
                  params) -> tuple[float, dict | None, Any]:
    """One CST cycle: (activation, outputs or None when gated off, memory after the cycle)."""
    a = clamp_activation(activation(inputs, memory, params))
    if a < threshold:
        return a, None, memory
    outputs, memory = proc(inputs, memory, params)
    return a, dict(outputs or {}), memory


def _same_output(new, old) -> bool:
    """Equal as outputs: a MemoryObject's timestamp is the shell's to set, so it is not compared."""
    if isinstance(new, MemoryObject) and isinstance(old, MemoryObject):
        return new.name == old.name and same(new.value, old.value) and same(new.evaluation, old.evaluation)
    return same(new, old)


def _is_vector_size(model) -> bool:
    return isinstance(model, int) and not isinstance(model, bool)


def _shared(value):
    """A plain tuple is stored as a Window: Drake deep-copies abstract state before every
    update, and a tuple of immutable values would be walked element by element for nothing."""
    return Window(value) if type(value) is tuple else value


class Codelet(LeafSystem):
    """The LeafSystem shell of one codelet (see module doc for the contract)."""

    codelet_name: str | None = None
    inputs: Mapping[str, Any] = {}
    outputs: Mapping[str, Any] = {}
    memory: Any = None
    params: Any = None
    period: float = DEFAULT_PERIOD
    threshold: float = 0.0
    clock: bool = False
    skip_unchanged: bool = True
    proc: Proc | None = None
    activation: Activation = staticmethod(always_active)

    def __init__(self, robot: str | None, *, name: str | None = None,
                 inputs: Mapping[str, Any] | None = None, outputs: Mapping[str, Any] | None = None,
                 proc: Proc | None = None, activation: Activation | None = None,
                 memory=_UNSET, params=_UNSET, period: float | None = None,
                 threshold: float | None = None, clock: bool | None = None,
                 skip_unchanged: bool | None = None, offset: float = 0.0):
        super().__init__()
        cls = type(self)
        self.codelet_name = name or cls.codelet_name or cls.__name__
        self.inputs = dict(cls.inputs if inputs is None else inputs)
        self.outputs = dict(cls.outputs if outputs is None else outputs)
        self.proc = proc or cls.proc
        self.activation = activation or cls.activation
        self.memory = cls.memory if memory is _UNSET else memory
        self.params = cls.params if params is _UNSET else params
        self.period = float(cls.period if period is None else period)
        self.offset = float(offset)
        self.threshold = float(cls.threshold if threshold is None else threshold)
        self.clock = bool(cls.clock if clock is None else clock)
        self.skip_unchanged = bool(cls.skip_unchanged if skip_unchanged is None else skip_unchanged)
        self._check()
        self.set_name(f"{robot}.{self.codelet_name}" if robot else self.codelet_name)

        self._ports = {}
        for key, model in self.inputs.items():
            if _is_vector_size(model):
                self._ports[key] = (self.DeclareVectorInputPort(key, model), True)
            elif isinstance(model, str):   # a string topic (the ARUCO JSON) is a Value[str] port
                self._ports[key] = (self.DeclareAbstractInputPort(key, AbstractValue.Make(model)), False)
            else:
                model_value = None if isinstance(model, type) else model
                self._ports[key] = (self.DeclareAbstractInputPort(key, abstract_value(model_value)), False)
        self._outputs = {key: self.DeclareAbstractState(abstract_value(value))
                         for key, value in self.outputs.items()}
        self._memory = self.DeclareAbstractState(abstract_value(self.memory))
        self._last_inputs = self.DeclareAbstractState(abstract_value(None))   # see skip_unchanged
        self._activation = self.DeclareDiscreteState(np.zeros(1))
        for key, index in self._outputs.items():
            self.DeclareStateOutputPort(key, index)
        self.DeclareStateOutputPort("activation", self._activation)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, self.offset, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)   # for tests: System.ExecuteForcedEvents runs one cycle now

    def _check(self):
        where = f"codelet {self.codelet_name!r}"
        if not callable(self.proc):
            raise TypeError(f"{where} has no proc")
        if not callable(self.activation):
            raise TypeError(f"{where}: activation must be callable")
        if not self.period > 0:
            raise ValueError(f"{where}: period must be positive, got {self.period}")
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"{where}: threshold must be in [0, 1], got {self.threshold}")
        if "activation" in self.outputs:
            raise ValueError(f"{where}: the output name 'activation' is the shell's")
        if self.clock and "time" in self.inputs:
            raise ValueError(f"{where}: with clock=True the input name 'time' is the shell's")
        for key, model in self.inputs.items():
            if _is_vector_size(model) and model < 1:
                raise ValueError(f"{where}: vector input {key!r} needs a positive size, got {model}")

    # ---- reading ----------------------------------------------------------------

    def read_inputs(self, context) -> dict:
        """The proc's inputs now: vector ports as read-only arrays, missing values as None."""
        values = {}
        for key, (port, is_vector) in self._ports.items():
            value = eval_or(port, context, abstract=not is_vector)
            if is_vector and value is not None:
                value = np.array(value, dtype=float)
                value.flags.writeable = False
            values[key] = value
        if self.clock:
            values["time"] = context.get_time()
        return values

    def output_value(self, context, key: str):
        """The current value of output `key` (the state behind its port)."""
        return context.get_abstract_state(int(self._outputs[key])).get_value()

    def memory_value(self, context):
        """The codelet's own memory in `context`."""
        return context.get_abstract_state(int(self._memory)).get_value()

    # ---- the cycle --------------------------------------------------------------

    def _update(self, context, state):
        values = self.read_inputs(context)
        key = None
        if self.skip_unchanged:
            # A Window is shared, not deep-copied, by Drake's per-update state copy.
            key = Window(tuple(v.tolist()) if isinstance(v, np.ndarray) else v for v in values.values())
            if same(key, context.get_abstract_state(int(self._last_inputs)).get_value()):
                return NOTHING
        memory = self.memory_value(context)
        a, outputs, new_memory = codelet_cycle(self.proc, self.activation, self.threshold,
                                               values, memory, self.params)
        changed = False
        if a != context.get_discrete_state(self._activation).get_value()[0]:
            state.get_mutable_discrete_state(self._activation).set_value([a])
            changed = True
        if outputs is not None:
            for name, value in outputs.items():
                if name not in self._outputs:
                    raise KeyError(f"{self.get_name()}: proc wrote {name!r}, not one of {list(self._outputs)}")
                old = self.output_value(context, name)
                if _same_output(value, old):
                    continue
                if isinstance(value, MemoryObject):
                    value = replace(value, timestamp=context.get_time())
                state.get_mutable_abstract_state(int(self._outputs[name])).set_value(_shared(value))
                changed = True
            if not same(new_memory, memory):
                state.get_mutable_abstract_state(int(self._memory)).set_value(_shared(new_memory))
                changed = True
        if self.skip_unchanged:
            last = context.get_abstract_state(int(self._last_inputs)).get_value()
            if changed:
                if last is not None:
                    state.get_mutable_abstract_state(int(self._last_inputs)).set_value(None)
                return None
            if last is None:
                # Inputs that changed nothing are kept, to skip the cycles while they stay the same.
                state.get_mutable_abstract_state(int(self._last_inputs)).set_value(key)
                return None
            # Inputs already kept, and these differ from them: they are changing (a percept, the
            # clock), and keeping each new set would cost an applied update for a skip that rarely
            # comes.  The cycle changed nothing, so Drake is told so.
            return NOTHING
        return None if changed else NOTHING
