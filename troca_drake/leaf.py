"""The LeafSystem every troca_drake system derives from: pydrake's, made cheaper to step.

On every simulator step after an update, Drake asks each system for its active witness
functions.  pydrake's trampoline for a Python system looks for a Python override of
``DoGetWitnessFunctions`` by name each time; that name is not bound, so pybind11 never
caches the miss, and the lookup cost about 1 us per system per step: 6 % of a paper
factory run's wall time (py-spy, native frames).  A C++ function under the name counts
as "not overridden", is cached once per class, and the base implementation runs.  It is
the bound ``GetWitnessFunctions``, so even a call through it would return the right list.
None of these systems declares a witness function.

``NOTHING`` is the status an update handler returns when it changed no state.  Drake then
keeps the context as it was: it does not copy the handler's state back (one Python
deepcopy per abstract state) nor invalidate what depends on it, so the outputs' caches
stay valid.  A handler that wrote state must not return it: the writes would be dropped.
"""
from __future__ import annotations

from pydrake.systems.framework import EventStatus
from pydrake.systems.framework import LeafSystem as _DrakeLeafSystem

NOTHING = EventStatus.DidNothing()


class LeafSystem(_DrakeLeafSystem):
    """pydrake's LeafSystem with the witness-function lookup cached (see module doc)."""

    DoGetWitnessFunctions = _DrakeLeafSystem.GetWitnessFunctions


def eval_or(port, context, default=None, abstract: bool = False):
    """``port.Eval(context)``, or `default` when the port has no value (not connected, not fixed).

    One call where ``HasValue`` then ``Eval`` is two: Drake raises only for a port
    with no value, and then ``HasValue`` confirms it (an error raised upstream, while
    computing a connected port's value, is raised again).  With `abstract` (an abstract
    port), ``EvalAbstract(context).get_value()``: the same object, without the type
    dispatch of pydrake's ``Eval`` (a quarter of its 2.4 us)."""
    try:
        return port.EvalAbstract(context).get_value() if abstract else port.Eval(context)
    except RuntimeError:
        if port.HasValue(context):
            raise
        return default
