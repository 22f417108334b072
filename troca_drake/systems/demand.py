"""Transport demand: the Simulation Manager's package traffic (paper 5.1).

"The Simulation Manager can also be used to randomly generate different
patterns of package transportation requests."  New packages come in from off
the floor at a cell's pickup spot — a scripted list with times, a Poisson
stream at a rate per hour, or shift-style bursts — each bound for another
cell's delivery spot or a free warehouse slot.  Its operator then registers it
with the General Manager from their phone (paper 3), which is how the robots
learn of it.  A package that reaches a cell spot as its destination is taken
into that cell after a while and leaves the floor.

Ports:
  inputs   custody (abstract CustodyState), demand_status (abstract, custody's
           answer to the last DemandEvent)
  outputs  demand_event (abstract DemandEvent for custody), arrivals (abstract
           tuple of Arrival: the packages brought in so far, for the phones and
           the metrics), demand (abstract DemandState, ground truth)
"""

from __future__ import annotations

from troca_drake.interfaces import abstract_value, value_type, replace
from troca_drake.leaf import LeafSystem
from troca_drake.noise import rng_for
from troca_drake.scenario import Location, Scenario
from troca_drake.systems.packages import DemandEvent

# A cell takes in a package delivered to one of its spots this long after it arrives.
INTAKE_DELAY = 30.0  # s
UNIFORM_TABLE = 1 << 12


@value_type
class Arrival:
    """A package brought onto the floor: what its operator registers with the GM."""

    seq: int
    time: float
    tag: int
    contents: str
    location: str
    destination: str
    cell: str                 # the cell it appeared at (whose operator registers it)


@value_type
class DemandState:
    next_index: int = 0       # next entry of the schedule to bring in
    event: DemandEvent | None = None
    event_seq: int = 0
    pending: Arrival | None = None
    arrivals: tuple = ()      # every Arrival so far
    deferred: int = 0         # times an arrival waited for a free spot or package
    counter: int = 0
    seen_at_destination: tuple = ()   # (tag, location, since) of packages waiting for intake


def schedule(scenario: Scenario) -> tuple[tuple[float, str, str, str], ...]:
    """(time, spot or "", destination or "", contents) of every planned arrival in the run."""
    d = scenario.demand
    if d.pattern == "scripted":
        return tuple(sorted((r.time, r.spot, r.destination, r.contents) for r in d.requests))
    if d.pattern == "none":
        return ()
    rng = rng_for(scenario.seed, "demand.schedule")
    times, t = [], 0.0
    if d.pattern == "poisson":
        while True:
            t += float(rng.exponential(3600.0 / d.rate_per_hour))
            if t >= scenario.duration:
                break
            times.append(t)
    else:  # bursts: the period's demand falls within its first burst_fraction, at a raised rate
        rate = d.rate_per_hour / d.burst_fraction
        period, burst = d.burst_period_s, d.burst_fraction * d.burst_period_s
        start = 0.0
        while start < scenario.duration:
            t = start
            while True:
                t += float(rng.exponential(3600.0 / rate))
                if t >= start + burst or t >= scenario.duration:
                    break
                times.append(t)
            start += period
    return tuple((round(t, 3), "", "", "") for t in times)


class TransportDemand(LeafSystem):
    """Brings packages in and takes delivered ones away (see module doc)."""

    def __init__(self, scenario: Scenario, locations: tuple[Location, ...], pool_tags: tuple[int, ...],
                 package_tags: tuple[int, ...], period: float = 0.5):
        """`package_tags`: every package's tag in custody's order (the scenario's, then the pool)."""
        super().__init__()
        self.set_name("transport_demand")
        d = scenario.demand
        self._schedule = schedule(scenario)
        self._to_shelf = d.to_shelf_fraction
        self._pool = tuple(pool_tags)
        self._all_tags = tuple(package_tags)
        by_name = {loc.name: loc for loc in locations}
        self._cell_of = {sp.name: c.name for c in scenario.cells for sp in c.spots}
        self._pickup = tuple(sp.name for c in scenario.cells for sp in c.spots if sp.role in ("pickup", "both"))
        self._delivery = tuple(sp.name for c in scenario.cells for sp in c.spots
                               if sp.role in ("delivery", "both"))
        self._slots = tuple(loc.name for loc in locations if loc.kind == "shelf_slot")
        self._locations = by_name
        self._uniform = rng_for(scenario.seed, "demand.choices").random(UNIFORM_TABLE)
        self._contents = ("gearbox", "bearings", "motor", "valve", "sensor kit", "cable set", "pump", "housing")
        self._custody = self.DeclareAbstractInputPort("custody", abstract_value(None))
        self._status = self.DeclareAbstractInputPort("demand_status", abstract_value(None))
        self._state = self.DeclareAbstractState(abstract_value(DemandState()))
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("demand_event", lambda: abstract_value(None),
                                       lambda ctx, out: out.set_value(self._demand(ctx).event),
                                       prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("arrivals", lambda: abstract_value(()),
                                       lambda ctx, out: out.set_value(self._demand(ctx).arrivals),
                                       prerequisites_of_calc=ticket)
        self.DeclareStateOutputPort("demand", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def planned(self) -> int:
        return len(self._schedule)

    def _demand(self, context) -> DemandState:
        return context.get_abstract_state(int(self._state)).get_value()

    def _u(self, state: DemandState) -> tuple[float, DemandState]:
        return float(self._uniform[state.counter % UNIFORM_TABLE]), replace(state, counter=state.counter + 1)

    def _pick(self, options, state: DemandState):
        u, state = self._u(state)
        return options[int(u * len(options))], state

    def step(self, t: float, state: DemandState, custody, status) -> DemandState:
        """One cycle: settle the last event, then bring in, or take away, one package."""
        if state.event is not None:
            if status is None or status.seq != state.event.seq:
                return state  # custody has not answered yet
            if state.event.kind == "appear" and status.success and state.pending is not None:
                state = replace(state, arrivals=state.arrivals + (state.pending,))
            state = replace(state, event=None, pending=None)
        occupied = {c.holder for c in custody.packages if c.kind == "location"}
        # Intake: a package standing at its destination cell spot leaves after a while.
        tags = self._all_tags
        waiting = []
        for i, c in enumerate(custody.packages):
            if c.kind == "location" and c.holder in self._cell_of and custody.destinations[i] == c.holder:
                since = next((s for tag, loc, s in state.seen_at_destination if tag == tags[i] and loc == c.holder), t)
                waiting.append((tags[i], c.holder, since))
        state = replace(state, seen_at_destination=tuple(waiting))
        for tag, loc, since in waiting:
            if t - since >= INTAKE_DELAY:
                event = DemandEvent(state.event_seq + 1, "depart", tag, loc)
                return replace(state, event=event, event_seq=event.seq)
        # Arrivals.
        if state.next_index >= len(self._schedule) or t < self._schedule[state.next_index][0]:
            return state
        _, spot, destination, contents = self._schedule[state.next_index]
        free_pool = [tag for tag, c in zip(tags, custody.packages) if c.kind == "offstage" and tag in self._pool]
        free_spots = [s for s in self._pickup if s not in occupied]
        if spot and spot in occupied:
            free_spots = []
        elif spot:
            free_spots = [spot]
        if not free_pool or not free_spots:
            return replace(state, deferred=state.deferred + 1)
        spot, state = self._pick(free_spots, state)
        if not destination:
            bound = set(custody.destinations)
            shelf = [s for s in self._slots if s not in occupied and s not in bound]
            cells = [s for s in self._delivery if self._cell_of[s] != self._cell_of[spot] and s not in bound]
            u, state = self._u(state)
            options = shelf if (u < self._to_shelf and shelf) or not cells else cells
            if not options:
                return replace(state, deferred=state.deferred + 1)
            destination, state = self._pick(options, state)
        if not contents:
            contents, state = self._pick(self._contents, state)
        tag = free_pool[0]
        event = DemandEvent(state.event_seq + 1, "appear", tag, spot, destination)
        arrival = Arrival(event.seq, round(t, 3), tag, contents, spot, destination, self._cell_of[spot])
        return replace(state, event=event, event_seq=event.seq, pending=arrival, next_index=state.next_index + 1)

    def _update(self, context, state_out):
        state = self._demand(context)
        new = self.step(context.get_time(), state, self._custody.Eval(context), self._status.Eval(context))
        if new is not state:
            state_out.get_mutable_abstract_state(int(self._state)).set_value(new)
