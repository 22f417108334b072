"""System 2's Planning codelet core (paper 4.2, Fig. 17): Soar decides, Python only translates.

A ``PlanningProblem`` is what the Planning codelet gathers from the Goal, Current
Perception and Visuo-Spatial memories: the goal kind (one per multistep codelet), the
robot's position and battery, the packages on board, the granted pickups, the chargers
and the exploration targets.  ``SoarPlanner.plan`` writes it as WMEs on Soar's
input-link, runs the agent until it writes its output and reads the output-link
commands back into a ``SoarPlan`` of symbolic steps (pick / place / charge / visit at a
named place).  The multistep codelets expand those steps into System 1 ``Plan``s
(routes, arm commands, messages).

Soar makes every decision, in ``soar/troca.soar``:

* transport: the order of picks and places -- at each decision one ``do-task`` operator
  per task that can be done next (a place of a package on board or picked earlier, a
  pick while a slot is free), the shortest leg from the plan's current position
  preferred, ties by task id;
* charge first: when the state of charge for the plan's travel plus the trip from its end
  to the nearest charger exceeds ``battery - reserve``, the plan is made again starting
  with "charge" at the charger nearest to the robot;
* explore: the target with the most unknown floor, then the oldest, then by name.

No Drake here: the module only needs ``soar_sml`` (pip ``soar-sml``).  Route lengths
come from ``PlanningProblem.costs`` (for instance A* lengths on the occupancy grid)
or are straight lines; they go to Soar as whole millimetres so that sums and ties are
exact and the same in every process.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
from dataclasses import dataclass
from numbers import Integral, Real

from troca_drake.interfaces import value_type

GOALS = ("transport", "charge", "explore")
ROBOT = "robot"                   # the place name of the robot's own position (also in `costs`)
SEED = 1                          # srand before every request
MAX_DECISIONS = 200               # Soar decision cycles allowed per request (a plan of 4
                                  # packages with a charge first takes about 25)
RULES = os.path.join(os.path.dirname(__file__), "soar", "troca.soar")


# ---- the problem and the plan ------------------------------------------------------------


@value_type
class Place:
    """A named point of the factory (a pick station, a shelf slot, a charger, ...)."""

    name: str
    x: float
    y: float


@value_type
class Delivery:
    """A package on board: placing it at its destination frees its slot."""

    request_id: int
    tag: int
    slot: int
    destination: Place


@value_type
class Pickup:
    """A granted request not yet picked: it needs a free slot, then a place at its destination."""

    request_id: int
    tag: int
    pickup: Place
    destination: Place


@value_type
class Target:
    """An exploration / inventory target: its unknown floor fraction and the time since the last visit."""

    name: str
    x: float
    y: float
    age: float = 0.0
    unknown: float = 0.0


@value_type
class PlanningProblem:
    """One plan request for System 2."""

    goal: str                                 # "transport", "charge" or "explore"
    x: float                                  # robot position, m
    y: float
    battery: float = 1.0                      # state of charge 0..1
    energy_per_m: float = 0.0                 # state of charge per metre driven
    reserve: float = 0.05                     # state of charge left on arrival at a charger
    free_slots: tuple[int, ...] = ()
    deliveries: tuple[Delivery, ...] = ()
    pickups: tuple[Pickup, ...] = ()
    chargers: tuple[Place, ...] = ()
    targets: tuple[Target, ...] = ()
    costs: tuple = ()                         # ((name_a, name_b, metres), ...); "robot" is the robot;
                                              # inf = unreachable; a pair given one way holds both ways


@value_type
class SymbolicStep:
    """One step of a System 2 plan."""

    action: str                               # "pick" | "place" | "charge" | "visit"
    place: Place
    request_id: int = 0
    tag: int = 0
    slot: int = -1


@value_type
class SoarPlan:
    """Soar's answer: the steps, the decision cycles it took and why."""

    steps: tuple[SymbolicStep, ...]
    decisions: int
    reason: str
    travel: float = 0.0                       # m, the plan's total route length as Soar summed it


# ---- validation ----------------------------------------------------------------------------


def _finite(value, field: str, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise ValueError(f"{field}: expected a finite number, got {value!r}")
    v = float(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{field}: {v} is outside [{lo}, {hi}]")
    return v


def _int(value, field: str, lo: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{field}: expected an integer, got {value!r}")
    if lo is not None and value < lo:
        raise ValueError(f"{field}: {value} is negative" if lo == 0 else f"{field}: {value} < {lo}")
    return int(value)


def _place(place, field: str, places: dict) -> str:
    if not isinstance(place, (Place, Target)):
        raise ValueError(f"{field}: expected a Place, got {type(place).__name__}")
    name = place.name
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise ValueError(f"{field}.name: expected a non-empty name without outer spaces, got {name!r}")
    if name == ROBOT:
        raise ValueError(f"{field}.name: {ROBOT!r} is reserved for the robot's position")
    xy = (_finite(place.x, f"{field}.x"), _finite(place.y, f"{field}.y"))
    if places.setdefault(name, xy) != xy:
        raise ValueError(f"{field}: place {name!r} is given at two positions {places[name]} and {xy}")
    return name


def validate(problem: PlanningProblem) -> dict[str, tuple[float, float]]:
    """Check every field; returns {place name: (x, y)} including the robot.  Raises ValueError naming the field."""
    if not isinstance(problem, PlanningProblem):
        raise ValueError(f"problem: expected a PlanningProblem, got {type(problem).__name__}")
    if problem.goal not in GOALS:
        raise ValueError(f"goal: {problem.goal!r} is not one of {GOALS}")
    places = {ROBOT: (_finite(problem.x, "x"), _finite(problem.y, "y"))}
    _finite(problem.battery, "battery", 0.0, 1.0)
    _finite(problem.energy_per_m, "energy_per_m", 0.0)
    _finite(problem.reserve, "reserve", 0.0, 1.0)
    free = [_int(s, f"free_slots[{i}]", 0) for i, s in enumerate(problem.free_slots)]
    if len(set(free)) != len(free):
        raise ValueError(f"free_slots: a slot is listed twice in {tuple(free)}")
    occupied, requests = set(), set()
    for i, d in enumerate(problem.deliveries):
        f = f"deliveries[{i}]"
        if not isinstance(d, Delivery):
            raise ValueError(f"{f}: expected a Delivery, got {type(d).__name__}")
        rid = _int(d.request_id, f"{f}.request_id")
        _int(d.tag, f"{f}.tag")
        slot = _int(d.slot, f"{f}.slot", 0)
        if slot in free or slot in occupied:
            raise ValueError(f"{f}.slot: slot {slot} is free or holds another package")
        if rid in requests:
            raise ValueError(f"{f}.request_id: request {rid} appears twice")
        occupied.add(slot)
        requests.add(rid)
        _place(d.destination, f"{f}.destination", places)
    for i, p in enumerate(problem.pickups):
        f = f"pickups[{i}]"
        if not isinstance(p, Pickup):
            raise ValueError(f"{f}: expected a Pickup, got {type(p).__name__}")
        rid = _int(p.request_id, f"{f}.request_id")
        _int(p.tag, f"{f}.tag")
        if rid in requests:
            raise ValueError(f"{f}.request_id: request {rid} appears twice")
        requests.add(rid)
        _place(p.pickup, f"{f}.pickup", places)
        _place(p.destination, f"{f}.destination", places)
    for i, c in enumerate(problem.chargers):
        _place(c, f"chargers[{i}]", places)
    names = set()
    for i, t in enumerate(problem.targets):
        f = f"targets[{i}]"
        if not isinstance(t, Target):
            raise ValueError(f"{f}: expected a Target, got {type(t).__name__}")
        _place(t, f, places)
        if t.name in names:
            raise ValueError(f"{f}.name: target {t.name!r} appears twice")
        names.add(t.name)
        _finite(t.age, f"{f}.age")
        _finite(t.unknown, f"{f}.unknown")
    for i, entry in enumerate(problem.costs):
        f = f"costs[{i}]"
        if not (isinstance(entry, tuple) and len(entry) == 3 and all(isinstance(n, str) for n in entry[:2])):
            raise ValueError(f"{f}: expected (name_a, name_b, metres), got {entry!r}")
        m = entry[2]
        if isinstance(m, bool) or not isinstance(m, Real) or math.isnan(float(m)) or float(m) < 0:
            raise ValueError(f"{f}: route length {m!r} is not a length >= 0 (inf = unreachable)")
    return places


def leg_lengths(problem: PlanningProblem, places: dict) -> dict[tuple[str, str], float]:
    """Metres between every ordered pair of places (itself 0); `costs` first, straight lines otherwise.

    A cost given for (a, b) also holds for (b, a) unless (b, a) is given too; costs naming
    places outside the problem are ignored; an infinite cost drops the leg (unreachable).
    """
    given = {}
    for a, b, m in problem.costs:
        given[(a, b)] = float(m)
    for (a, b), m in list(given.items()):
        given.setdefault((b, a), m)
    legs = {}
    for a, (ax, ay) in places.items():
        for b, (bx, by) in places.items():
            m = 0.0 if a == b else given.get((a, b), math.hypot(bx - ax, by - ay))
            if math.isfinite(m):
                legs[(a, b)] = m
    return legs


def drivable_legs(problem: PlanningProblem, legs: dict) -> dict[tuple[str, str], float]:
    """The legs a plan for `problem` could drive or check, of all of `legs`.

    An exploration plan visits one target, from the robot or from the charger it charges
    at first, and checks its energy by the trip on to a charger: a leg between two targets
    is never used.  Soar joins every leg with every charger for every place (the
    nearest-charger rule), so a paper-factory exploration problem (19 places) took 23 ms
    with all 361 legs, and the plan is the same without the target-to-target ones."""
    if problem.goal != "explore":
        return legs
    chargers = {c.name for c in problem.chargers}
    return {(a, b): m for (a, b), m in legs.items() if a == ROBOT or a in chargers or b in chargers}


# ---- the Soar planner ------------------------------------------------------------------------


@dataclass
class _Task:
    id: int
    action: str
    place: str
    request_id: int
    tag: int
    slot: int | None = None
    after: int | None = None


def _tasks(problem: PlanningProblem) -> list[_Task]:
    """Transport tasks in their tie-break order: by request id, a pick before its place."""
    raw = [(d.request_id, 1, "place", d.destination.name, d.tag, d.slot, None) for d in problem.deliveries]
    for p in problem.pickups:
        raw.append((p.request_id, 0, "pick", p.pickup.name, p.tag, None, None))
        raw.append((p.request_id, 1, "place", p.destination.name, p.tag, None, "pick"))
    tasks, pick_id = [], {}
    for i, (rid, _, action, place, tag, slot, after) in enumerate(sorted(raw, key=lambda r: r[:2]), start=1):
        if action == "pick":
            pick_id[rid] = i
        tasks.append(_Task(i, action, place, rid, tag, slot, pick_id[rid] if after else None))
    return tasks


# One Soar kernel per process: Soar keeps global state, and two kernels whose agents share a
# name crash the process on shutdown.  Each SoarPlanner is an agent of its own in it.
_kernel = None
_kernel_lock = threading.RLock()      # every call into Soar holds it
_agents = itertools.count()


def _shared_kernel():
    global _kernel
    if _kernel is None:
        import soar_sml  # imported here so the module loads (and validates) without Soar

        kernel = soar_sml.Kernel.CreateKernelInCurrentThread(True, 0)   # 0: no network listener
        if kernel is None or kernel.HadError():
            raise RuntimeError("Soar: could not create a kernel: "
                               + (kernel.GetLastErrorDescription() if kernel else "no kernel"))
        _kernel = kernel
    return _kernel


class SoarPlanner:
    """One Soar agent with troca.soar sourced once; `plan` answers one request at a time.

    Each request starts from ``init-soar`` and ``srand SEED`` and writes its WMEs in sorted
    order, so the same problem gives the same plan in any process and any planner.
    Thread-safe (one lock for the process's kernel); `close` (or a with block) destroys
    the agent.
    """

    def __init__(self, rules: str = RULES, max_decisions: int = MAX_DECISIONS, seed: int = SEED):
        self.max_decisions = _int(max_decisions, "max_decisions", 1)
        self.seed = _int(seed, "seed", 0)
        with _kernel_lock:
            self._kernel = _shared_kernel()
            self._agent = self._kernel.CreateAgent(f"troca_planner_{next(_agents)}")
            if self._agent is None:
                raise RuntimeError(f"Soar: could not create an agent: {self._kernel.GetLastErrorDescription()}")
            try:
                for command in ("trace 0", f"soar max-nil-output-cycles {self.max_decisions}"):
                    self._command(command)
                out = self._command(f'source "{rules}"')
                if "rror" in out:
                    raise RuntimeError(f"Soar: sourcing {rules} failed: {out.strip()}")
            except RuntimeError:
                self.close()
                raise
            self._agent.SetOutputLinkChangeTracking(True)

    def _command(self, command: str) -> str:
        out = self._agent.ExecuteCommandLine(command)
        if not self._agent.GetLastCommandLineResult():
            raise RuntimeError(f"Soar: `{command}` failed: {out.strip()}")
        return out

    def close(self) -> None:
        with _kernel_lock:
            if self._agent is not None:
                self._kernel.DestroyAgent(self._agent)
                self._agent = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- one request -----------------------------------------------------------------------

    def plan(self, problem: PlanningProblem) -> SoarPlan:
        places = validate(problem)
        legs = drivable_legs(problem, leg_lengths(problem, places))
        tasks = _tasks(problem) if problem.goal == "transport" else []
        with _kernel_lock:
            if self._agent is None:
                raise RuntimeError("Soar: the planner is closed")
            commands, decisions = self._run(problem, places, legs, tasks)
        return _read_plan(problem, places, commands, decisions, tasks)

    def _run(self, problem, places, legs, tasks):
        a = self._agent
        self._command("init-soar")
        self._command(f"srand {self.seed}")
        root = a.CreateIdWME(a.GetInputLink(), "problem")
        try:
            a.CreateStringWME(root, "goal", problem.goal)
            a.CreateFloatWME(root, "battery", float(problem.battery))
            a.CreateFloatWME(root, "reserve", float(problem.reserve))
            a.CreateFloatWME(root, "energy-per-m", float(problem.energy_per_m))
            for name in sorted(places):
                a.CreateStringWME(root, "place", name)
            for slot in sorted(problem.free_slots):
                a.CreateIntWME(root, "free-slot", int(slot))
            for (src, dst), metres in sorted(legs.items()):
                leg = a.CreateIdWME(root, "leg")
                a.CreateStringWME(leg, "from", src)
                a.CreateStringWME(leg, "to", dst)
                a.CreateIntWME(leg, "mm", int(round(metres * 1000.0)))
            for t in tasks:
                w = a.CreateIdWME(root, "task")
                a.CreateIntWME(w, "id", t.id)
                a.CreateStringWME(w, "action", t.action)
                a.CreateStringWME(w, "place", t.place)
                a.CreateIntWME(w, "request", t.request_id)
                a.CreateIntWME(w, "tag", t.tag)
                if t.slot is not None:
                    a.CreateIntWME(w, "slot", t.slot)
                if t.after is not None:
                    a.CreateIntWME(w, "after", t.after)
            for rank, c in enumerate(sorted({c.name for c in problem.chargers})):   # every goal's energy check
                w = a.CreateIdWME(root, "charger")
                a.CreateStringWME(w, "name", c)
                a.CreateIntWME(w, "rank", rank)
            if problem.goal == "explore":
                for rank, t in enumerate(sorted(problem.targets, key=lambda t: t.name)):
                    w = a.CreateIdWME(root, "target")
                    a.CreateStringWME(w, "name", t.name)
                    a.CreateIntWME(w, "rank", rank)
                    a.CreateFloatWME(w, "unknown", float(t.unknown))
                    a.CreateFloatWME(w, "age", float(t.age))
            if not a.Commit() and a.IsCommitRequired():
                raise RuntimeError("Soar: the input-link could not be committed")
            start = a.GetDecisionCycleCounter()
            a.RunSelfTilOutput()
            decisions = a.GetDecisionCycleCounter() - start
            commands = [_command_dict(a.GetCommand(i)) for i in range(a.GetNumberCommands())]
            a.ClearOutputLinkChanges()
        finally:
            a.DestroyWME(root)
            a.Commit()
        if not any(name == "plan" for name, _ in commands):
            raise RuntimeError(f"Soar wrote no plan within {decisions} decision cycles "
                               f"(limit {self.max_decisions}) for goal {problem.goal!r}")
        return commands, decisions


def _command_dict(cmd) -> tuple[str, dict]:
    values = {}
    for j in range(cmd.GetNumberChildren()):
        child = cmd.GetChild(j)
        kind = child.GetValueType()
        if kind == "int":
            values[child.GetAttribute()] = child.ConvertToIntElement().GetValue()
        elif kind == "double":
            values[child.GetAttribute()] = child.ConvertToFloatElement().GetValue()
        else:
            values[child.GetAttribute()] = child.GetValueAsString()
    return cmd.GetCommandName(), values


def _read_plan(problem, places, commands, decisions, tasks) -> SoarPlan:
    """Turn the output-link commands into a SoarPlan (RuntimeError if they make no sense)."""
    by_name = {}
    for d in problem.deliveries:
        by_name[d.destination.name] = d.destination
    for p in problem.pickups:
        by_name[p.pickup.name] = p.pickup
        by_name[p.destination.name] = p.destination
    for c in problem.chargers:
        by_name[c.name] = c
    for t in problem.targets:
        by_name[t.name] = Place(t.name, t.x, t.y)
    summary = next(v for name, v in commands if name == "plan")
    raw = sorted((v for name, v in commands if name == "step"), key=lambda v: v.get("index", -1))
    steps = []
    for i, v in enumerate(raw):
        try:
            action, place = v["action"], by_name[v["place"]]
            if v["index"] != i or action not in ("pick", "place", "charge", "visit"):
                raise KeyError("index/action")
            steps.append(SymbolicStep(action, place, int(v["request"]), int(v["tag"]), int(v["slot"])))
        except KeyError as e:
            raise RuntimeError(f"Soar wrote a malformed step {v!r} ({e})") from None
    if summary.get("steps") != len(steps):
        raise RuntimeError(f"Soar's plan announces {summary.get('steps')} steps and wrote {len(steps)}")
    travel = summary.get("travel", 0) / 1000.0
    energy = next((v for name, v in commands if name == "energy"), None)
    first = next((v for name, v in commands if name == "charge-first"), None)

    parts = []
    if first is not None:
        parts.append(f"charge first: {first['need']:.2f} needed, {first['available']:.2f} left")
    if problem.goal == "transport":
        done = {(s.action, s.request_id) for s in steps}
        skipped = sorted({t.request_id for t in tasks if (t.action, t.request_id) not in done})
        body = ", ".join(f"{s.action} {s.request_id} at {s.place.name}"
                         for s in steps if s.action != "charge") or "nothing to transport"
        parts.append(f"order: {body} ({travel:.1f} m)")
        if skipped:
            parts.append(f"not planned (no free slot or no route): requests {skipped}")
    elif problem.goal == "charge":
        parts.append(f"charge at {steps[0].place.name} ({travel:.1f} m)" if steps else "no reachable charger")
    else:
        visit = next((s for s in steps if s.action == "visit"), None)
        if visit is None:
            parts.append("no reachable target")
        else:
            t = next(t for t in problem.targets if t.name == visit.place.name)
            parts.append(f"visit {t.name}: unknown {t.unknown:.2f}, age {t.age:.0f} s")
    if first is None and energy is not None and problem.goal != "charge":
        parts.append(f"battery lasts: {energy['need']:.2f} needed, {energy['available']:.2f} left")
    elif first is None and problem.goal != "charge" and not problem.chargers:
        parts.append("no charger known: battery not checked")
    elif first is None and problem.goal != "charge":
        parts.append("no reachable charger from the plan's end: battery not checked")
    return SoarPlan(tuple(steps), int(decisions), "; ".join(parts), travel)


# ---- the module's default planner --------------------------------------------------------------

_default: SoarPlanner | None = None
_default_lock = threading.Lock()


def soar_plan(problem: PlanningProblem, planner: SoarPlanner | None = None) -> SoarPlan:
    """Plan `problem` with `planner`, or with one planner per process created on first use."""
    global _default
    if planner is None:
        validate(problem)            # a malformed problem fails before any kernel is made
        with _default_lock:
            if _default is None:
                _default = SoarPlanner()
            planner = _default
    return planner.plan(problem)
