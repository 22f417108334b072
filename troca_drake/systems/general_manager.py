"""The General Manager (GM): the factory's registry, as a 1 Hz agent on the network.

Paper 3 and 5.2 (Fig. 22): the GM is a software-only agent holding the common
registry of packages and their contents, of every pickup/delivery spot and
shelf slot with its AR tag, and of the persons (users with roles and
contacts).  Robots reach it through sockets, operators through a smartphone
application that logs in and keeps pinging; the GM notifies operators and asks
them for advice when it cannot decide.

Shape (DESIGN principle 7): `gm_step(config, state, inbox, t)` is a pure
function from the registry and the new inbox entries to the next registry and
the messages to send; `GeneralManager` is the thin LeafSystem around it.

Ports:
  input   inbox     abstract: tuple of (delivery_seq, Message) from the Network
  output  outbox    abstract: Window of the GM's most recent Messages (from state)
  output  registry  abstract: GMState (from state), for metrics, logs and tests
Events:  a periodic unrestricted update every `period` (1 s); with `db_path`,
         an initialization publish (new database) and a periodic publish that
         mirrors the journal and the changed rows to SQLite (gm_store.py).

Rules (docs/protocol.md has them all):
- Only a logged-in operator (a phone with a session) may register packages,
  acknowledge receipts, list the registry or answer advice.  A wrong password
  is rejected and counted; five in a row lock the user for 60 s.
- A logged-in operator whose phone stops pinging for `presence_timeout` s
  becomes unavailable, and available again on its next ping.
- A request goes open -> claimed -> picked -> delivered; a failure report, or
  silence of the serving robot beyond `robot_timeout`, reopens it.  A claim is
  granted to exactly one robot: among the claims on an open request in one
  step, the earliest sent_at wins, then the robot name, then msg_id.
- No request is ever lost: `check_invariants(state)` lists violations.
- A robot's `help_request` becomes advice for an available operator of the
  request's pickup or destination cell, else anyone logged in (by user name);
  the choice goes back to the robot as `help_answer`, or the GM picks the first
  option after `help_timeout` s.  An operator's `operator_message` is forwarded
  to the robot with a `ref`; the robot's `operator_reply` quoting it goes back
  to the operator's phone.
- Passwords: the simulation derives each operator's password with
  `operator_password(seed, user)`; the GM stores only its salted scrypt hash and
  never logs a password.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Iterable

from troca_drake import messages as msgs
from troca_drake.interfaces import abstract_value, replace
from troca_drake.leaf import LeafSystem, eval_or
from troca_drake.messages import BROADCAST, GM, MAX_NAME, Message, Window, append_window, fingerprint, validate

# Request statuses.  Active ones hold the package's one live request.
OPEN, CLAIMED, PICKED, DELIVERED, CANCELLED = "open", "claimed", "picked", "delivered", "cancelled"
STATUSES = (OPEN, CLAIMED, PICKED, DELIVERED, CANCELLED)
ACTIVE = (OPEN, CLAIMED, PICKED)
# Presence of a person.
OFFLINE, AVAILABLE, UNAVAILABLE = "offline", "available", "unavailable"
# Inventory discrepancy kinds (paper 3, Warehouse Inventory).
MISSING, MISPLACED, UNKNOWN_TAG = "missing", "misplaced", "unknown_tag"
# m: a claimed package seen this close to the robot that claimed it may be in its gripper, its
# pickup not yet reported (seed 29, 193 s: seen lifted past the slot above its own, and "moved" there).
PICKING_RADIUS = 2.0
LIST_KINDS = ("packages", "requests", "persons", "locations", "discrepancies")

# scrypt parameters for the stored password hashes (about 5 ms per hash here).
SCRYPT_N, SCRYPT_R, SCRYPT_P, SCRYPT_LEN = 2 ** 11, 8, 1, 32
RECENT_REJECTIONS = 32
TIME_EPS = 1e-9


def phone_of(user: str) -> str:
    """The network agent name of `user`'s phone."""
    return f"phone.{user}"


def operator_password(seed: int, user: str) -> str:
    """The password the simulation gives `user` under scenario `seed` (HMAC-SHA256, hex)."""
    key = hashlib.sha256(f"troca-drake operator password key / seed {int(seed)}".encode()).digest()
    return hmac.new(key, user.encode(), hashlib.sha256).hexdigest()


def password_salt(seed: int, user: str) -> bytes:
    key = hashlib.sha256(f"troca-drake password salt / seed {int(seed)}".encode()).digest()
    return hmac.new(key, user.encode(), hashlib.sha256).digest()[:16]


def hash_password(password: str, salt: bytes) -> str:
    return hashlib.scrypt(password.encode("utf-8", "surrogatepass"), salt=salt, n=SCRYPT_N, r=SCRYPT_R,
                          p=SCRYPT_P, dklen=SCRYPT_LEN).hex()


class FrozenMap(Mapping):
    """An immutable mapping, iterated in key order, shared rather than copied."""

    __slots__ = ("_d",)

    def __init__(self, items: Any = ()):
        self._d = dict(items)

    def __getitem__(self, key):
        return self._d[key]

    def __iter__(self):
        return iter(sorted(self._d))

    def __len__(self):
        return len(self._d)

    def __contains__(self, key):
        return key in self._d

    def get(self, key, default=None):
        return self._d.get(key, default)

    def __eq__(self, other):
        return isinstance(other, Mapping) and dict(self.items()) == dict(other.items())

    def __hash__(self):
        return hash(tuple(self.items()))

    def __repr__(self):
        return f"FrozenMap({dict(self.items())!r})"

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        return (FrozenMap, (dict(self._d),))

    def thaw(self) -> dict:
        return dict(self._d)


# ---- registry records -----------------------------------------------------------------

@dataclass(frozen=True)
class LocationRec:
    name: str
    kind: str            # "spot", "shelf_slot" or "charger"
    tag: int
    owner: str           # its cell or shelf ("" for a charger)
    x: float
    y: float


@dataclass(frozen=True)
class PackageRec:
    tag: int
    contents: str
    location: str        # a location name, a robot name (carried), or "" (unknown)
    destination: str     # "" once delivered, or for none
    registered_by: str
    registered_at: float
    request_id: int = 0  # its latest request, 0 for none
    located_at: float = 0.0   # s, when the registry last changed where it is


@dataclass(frozen=True)
class PersonRec:
    user: str
    role: str
    contact: str
    cell: str
    password_hash: str
    salt: str
    presence: str = OFFLINE
    session: str = ""            # the phone agent logged in as this user
    last_ping: float | None = None
    logins: int = 0
    failed_logins: int = 0
    failed_streak: int = 0
    locked_until: float = -1.0


@dataclass(frozen=True)
class RequestRec:
    request_id: int
    tag: int
    pickup: str
    destination: str
    status: str
    created_at: float
    created_by: str
    robot: str = ""              # the robot serving it (claimed / picked)
    last_robot: str = ""         # the robot that served it last
    claimed_at: float | None = None
    picked_at: float | None = None
    delivered_at: float | None = None
    failed_at: float | None = None
    failures: int = 0
    reason: str = ""             # of the last failure or cancellation
    on_hold: bool = False        # waiting for advice
    acknowledged_by: str = ""
    acknowledged_at: float | None = None


@dataclass(frozen=True)
class RobotRec:
    name: str
    tag: int
    x: float | None = None
    y: float | None = None
    theta: float | None = None
    battery: float | None = None
    task: int = 0
    last_heard: float | None = None
    silent: bool = False
    reports: int = 0


@dataclass(frozen=True)
class Discrepancy:
    discrepancy_id: int
    time: float
    robot: str
    kind: str            # MISSING, MISPLACED or UNKNOWN_TAG
    location: str
    tag: int
    detail: str


@dataclass(frozen=True)
class AdviceRec:
    advice_id: int
    request_id: int
    question: str
    options: tuple[str, ...]
    created_at: float
    asked_user: str = ""
    asked_at: float | None = None
    choice: str = ""
    answered_by: str = ""
    answered_at: float | None = None


@dataclass(frozen=True)
class HelpRec:
    """A robot's help_request, relayed to an operator as the advice of the same id."""

    advice_id: int
    robot: str
    ref_msg_id: int              # the help_request's msg_id
    request_id: int              # 0 for none
    situation: str
    question: str                # as the robot asked it
    options: tuple[str, ...]
    created_at: float
    choice: str = ""
    answered_by: str = ""        # the operator, or the GM's name on timeout
    answered_at: float | None = None
    timed_out: bool = False      # answered by the GM with the first option


@dataclass(frozen=True)
class ChatRec:
    """An operator_message forwarded to a robot, and the robot's replies."""

    ref: int
    user: str
    robot: str
    text: str
    sent_at: float
    replies: int = 0
    replied_at: float | None = None   # the first reply
    reply: str = ""                   # the last reply


@dataclass(frozen=True)
class Event:
    """One journal entry; the journal is append-only and numbered 1, 2, ..."""

    seq: int
    time: float
    kind: str
    actor: str
    subject: str
    detail: str


COUNTER_NAMES = ("handled", "accepted", "rejected", "logins", "failed_logins", "created", "claims_granted",
                 "picked", "delivered", "failures", "reopened", "cancelled", "acknowledged", "notifications",
                 "advice_asked", "advice_answered", "discrepancies", "missed", "outbox_overflow", "sent",
                 "help_requested", "help_answered", "help_timed_out", "operator_messages", "operator_replies")


@dataclass(frozen=True)
class GMState:
    """The registry and the GM's bookkeeping, all immutable."""

    time: float
    locations: FrozenMap          # name -> LocationRec
    static_tags: FrozenMap        # tag -> (object kind, name) for locations, chargers and robots
    packages: FrozenMap           # tag -> PackageRec
    persons: FrozenMap            # user -> PersonRec
    requests: FrozenMap           # request_id -> RequestRec
    robots: FrozenMap             # name -> RobotRec
    advice: FrozenMap             # advice_id -> AdviceRec
    unknown_tags: FrozenMap       # tag -> location where it was seen
    discrepancies: tuple          # every Discrepancy, in order
    counters: FrozenMap           # COUNTER_NAMES -> int
    rejected_by_reason: FrozenMap  # category -> int
    journal: Window               # the most recent Events (the store has them all)
    next_event: int = 1
    next_request: int = 1
    next_advice: int = 1
    next_msg_id: int = 1
    last_seq: int = 0             # the last inbox delivery_seq handled
    inbox_junk: tuple = ()        # fingerprints of unidentifiable inbox entries last seen
    recent_rejections: tuple = ()  # (time, sender, msg_id, reason)
    listing: tuple = ()           # the open request list last broadcast
    help: FrozenMap = FrozenMap()   # advice_id -> HelpRec, the robots' help requests
    chats: FrozenMap = FrozenMap()  # ref -> ChatRec, operator messages to robots
    next_ref: int = 1

    def __deepcopy__(self, memo):
        return self

    def counter(self, name: str) -> int:
        return self.counters.get(name, 0)


@dataclass(frozen=True)
class GMConfig:
    name: str = GM
    period: float = 1.0
    presence_timeout: float = 30.0
    robot_timeout: float = 10.0
    robots: tuple[str, ...] = ()
    peers: tuple[str, ...] | None = None   # agents the GM answers; None: anyone
    outbox_capacity: int = 256
    journal_window: int = 4096
    max_failures: int = 3
    max_listing: int = 50
    lock_after: int = 5
    lock_s: float = 60.0
    help_timeout: float = 120.0   # s a help_request waits for an operator before the GM picks its first option


# ---- the initial registry ---------------------------------------------------------------

def initial_state(scenario, config: GMConfig) -> GMState:
    """The registry at t=0: the scenario's locations, chargers, robots, persons and packages.

    Every package with a destination gets an open request.
    """
    from troca_drake.scenario import locations
    locs: dict[str, LocationRec] = {}
    tags: dict[int, tuple[str, str]] = {}
    for loc in locations(scenario):
        locs[loc.name] = LocationRec(loc.name, loc.kind, int(loc.tag), loc.owner, float(loc.grasp[0]),
                                     float(loc.grasp[1]))
        tags[int(loc.tag)] = (loc.kind, loc.name)
    for charger in scenario.chargers:
        locs[charger.name] = LocationRec(charger.name, "charger", int(charger.tag), "", float(charger.pose[0]),
                                         float(charger.pose[1]))
        tags[int(charger.tag)] = ("charger", charger.name)
    robots = {}
    for robot in scenario.robots:
        robots[robot.name] = RobotRec(robot.name, int(robot.tag))
        tags[int(robot.tag)] = ("robot", robot.name)
    persons = {}
    for op in scenario.operators:
        salt = password_salt(scenario.seed, op.user)
        persons[op.user] = PersonRec(op.user, op.role, op.contact, op.cell,
                                     hash_password(operator_password(scenario.seed, op.user), salt), salt.hex())
    empty = FrozenMap()
    state = GMState(0.0, FrozenMap(locs), FrozenMap(tags), empty, FrozenMap(persons), empty, FrozenMap(robots),
                    empty, empty, (), FrozenMap({n: 0 for n in COUNTER_NAMES}), empty, Window())
    w = _Work(config, state, 0.0)
    for user in sorted(persons):
        w.event("person_registered", "scenario", user, f"role {persons[user].role}")
    for package in scenario.packages:
        w.put("packages", int(package.tag), PackageRec(int(package.tag), package.contents, package.location,
                                                      package.destination, "scenario", 0.0))
        w.event("package_registered", "scenario", f"package {package.tag}",
                f"{package.contents} at {package.location}")
        if package.destination:
            _create_request(w, int(package.tag), "scenario")
    return w.freeze()


# ---- the working copy one step edits ----------------------------------------------------

class _Reject(Exception):
    """A refused message.  `info_tag`: answer with that package's package_info instead of
    `rejected` (a stale or duplicate registration: the sender learns what the registry knows)."""

    def __init__(self, category: str, reason: str, info_tag: int | None = None):
        super().__init__(reason)
        self.category = category
        self.reason = reason
        self.info_tag = info_tag


class _Work:
    """A mutable working copy of a GMState, local to one step (copy on write)."""

    MAPS = ("packages", "persons", "requests", "robots", "advice", "unknown_tags", "help", "chats")

    def __init__(self, config: GMConfig, state: GMState, t: float):
        self.cfg = config
        self.s = state
        self.t = t
        self.maps: dict[str, dict] = {}
        self.counters = state.counters.thaw()
        self.reasons = state.rejected_by_reason.thaw()
        self.events: list[Event] = []
        self.discrepancies: list[Discrepancy] = []
        self.out: list[Message] = []
        self.rejections: list[tuple] = []
        self.next_event = state.next_event
        self.next_request = state.next_request
        self.next_advice = state.next_advice
        self.next_msg_id = state.next_msg_id
        self.next_ref = state.next_ref
        self._sessions: dict[str, str] | None = None
        self.junk: tuple[str, ...] = state.inbox_junk

    def get(self, name: str) -> Mapping:
        return self.maps[name] if name in self.maps else getattr(self.s, name)

    def put(self, name: str, key, value) -> None:
        if name not in self.maps:
            self.maps[name] = getattr(self.s, name).thaw()
        self.maps[name][key] = value
        if name == "persons":
            self._sessions = None

    def delete(self, name: str, key) -> None:
        if name not in self.maps:
            self.maps[name] = getattr(self.s, name).thaw()
        self.maps[name].pop(key, None)

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def event(self, kind: str, actor: str, subject: str, detail: str = "") -> None:
        self.events.append(Event(self.next_event, self.t, kind, actor, subject, detail))
        self.next_event += 1

    def send(self, kind: str, recipient: str, **fields) -> None:
        self.out.append(msgs.make(kind, self.cfg.name, recipient, self.next_msg_id, self.t, **fields))
        self.next_msg_id += 1

    def may_answer(self, agent: Any) -> bool:
        return isinstance(agent, str) and 0 < len(agent) <= MAX_NAME and agent != self.cfg.name and (
            self.cfg.peers is None or agent in self.cfg.peers)

    def session_user(self, phone: str) -> str | None:
        if self._sessions is None:
            self._sessions = {p.session: p.user for p in self.get("persons").values() if p.session}
        return self._sessions.get(phone)

    def freeze(self) -> GMState:
        s = self.s
        updates = {name: FrozenMap(d) for name, d in self.maps.items()}
        journal = append_window(s.journal, self.events, self.cfg.journal_window)
        return replace(s, time=self.t, counters=FrozenMap(self.counters), rejected_by_reason=FrozenMap(self.reasons),
                       discrepancies=s.discrepancies + tuple(self.discrepancies) if self.discrepancies
                       else s.discrepancies, journal=journal, next_event=self.next_event,
                       next_request=self.next_request, next_advice=self.next_advice, next_msg_id=self.next_msg_id,
                       next_ref=self.next_ref,
                       recent_rejections=(s.recent_rejections + tuple(self.rejections))[-RECENT_REJECTIONS:],
                       **updates)


# ---- helpers ------------------------------------------------------------------------------

def _create_request(w: _Work, tag: int, by: str) -> int:
    package = w.get("packages")[tag]
    rid = w.next_request
    w.next_request += 1
    w.put("requests", rid, RequestRec(rid, tag, package.location, package.destination, OPEN, w.t, by))
    w.put("packages", tag, replace(package, request_id=rid))
    w.count("created")
    w.event("request_created", by, f"request {rid}", f"package {tag} {package.location} -> {package.destination}")
    return rid


def serviceable(view, request: RequestRec) -> bool:
    """An open request a robot can take: not on hold, its package at the request's pickup location.

    `view` is a GMState or the working copy of one step.
    """
    if request.status != OPEN or request.on_hold:
        return False
    if isinstance(view, _Work):
        packages, places = view.get("packages"), view.s.locations
    else:
        packages, places = view.packages, view.locations
    package = packages.get(request.tag)
    return package is not None and package.location == request.pickup and request.pickup in places


def open_requests(state: GMState) -> tuple[tuple, ...]:
    """The serviceable open requests as message records, by request id."""
    return tuple((r.request_id, r.tag, r.pickup, r.destination, r.created_at)
                 for r in state.requests.values() if serviceable(state, r))


def _listing(w: _Work) -> tuple[tuple, ...]:
    return tuple((r.request_id, r.tag, r.pickup, r.destination, r.created_at)
                 for r in w.get("requests").values() if serviceable(w, r))


def _move_package(w: _Work, tag: int, location: str) -> None:
    """The package stands (or is carried) at `location`; its live request follows it."""
    package = w.get("packages")[tag]
    w.put("packages", tag, replace(package, location=location, located_at=w.t))
    request = w.get("requests").get(package.request_id)
    if request is not None and request.status in (OPEN, CLAIMED) and location in w.s.locations:
        w.put("requests", request.request_id, replace(request, pickup=location))


def _cell_operators(w: _Work, location: str) -> list[PersonRec]:
    loc = w.s.locations.get(location)
    if loc is None:
        return []
    return [p for p in w.get("persons").values() if p.session and p.presence == AVAILABLE and p.cell == loc.owner]


def _notify(w: _Work, request: RequestRec, text: str) -> None:
    for person in _cell_operators(w, request.destination):
        w.send("notification", person.session, text=text, request_id=request.request_id, tag=request.tag)
        w.count("notifications")


def _ask_advice(w: _Work, request: RequestRec, question: str, options: tuple[str, ...]) -> None:
    helps = w.get("help")
    pending = [a for a in w.get("advice").values()
               if a.request_id == request.request_id and not a.choice and a.advice_id not in helps]
    if pending:
        return
    aid = w.next_advice
    w.next_advice += 1
    w.put("advice", aid, AdviceRec(aid, request.request_id, question, options, w.t))
    w.event("advice_needed", w.cfg.name, f"request {request.request_id}", question)
    _route_advice(w, aid)


def _help_cells(w: _Work, request_id: int) -> set[str]:
    """The cells owning the pickup and destination of request `request_id` (none for 0 or unknown)."""
    request = w.get("requests").get(request_id)
    if request is None:
        return set()
    return {w.s.locations[n].owner for n in (request.pickup, request.destination)
            if n in w.s.locations and w.s.locations[n].owner}


def _route_advice(w: _Work, aid: int) -> None:
    """Send a pending advice request to an available person.

    The GM's own questions go to a supervisor first, then an operator; a robot's
    help question goes to an operator of the request's pickup or destination
    cell first, then anyone logged in.  Ties by user name.
    """
    a = w.get("advice")[aid]
    people = [p for p in w.get("persons").values() if p.session and p.presence == AVAILABLE]
    help_rec = w.get("help").get(aid)
    if help_rec is None:
        people.sort(key=lambda p: (p.role != "supervisor", p.user))
    else:
        cells = _help_cells(w, help_rec.request_id)
        people.sort(key=lambda p: (not (p.cell and p.cell in cells), p.user))
    if not people:
        return
    person = people[0]
    w.put("advice", aid, replace(a, asked_user=person.user, asked_at=w.t))
    extra = {} if help_rec is None else {"robot": help_rec.robot}
    w.send("advice_request", person.session, advice_id=aid, request_id=a.request_id, question=a.question,
           options=a.options, **extra)
    w.count("advice_asked")
    w.event("advice_asked", w.cfg.name, f"advice {aid}", f"asked {person.user}")


def _close_advice(w: _Work, request_id: int, why: str) -> None:
    """Pending advice on a request that settled by itself is closed by the GM."""
    helps = w.get("help")
    for a in list(w.get("advice").values()):
        if a.request_id == request_id and not a.choice and a.advice_id not in helps:   # a robot's question stays
            w.put("advice", a.advice_id, replace(a, choice="obsolete", answered_by=w.cfg.name, answered_at=w.t))
            w.event("advice_closed", w.cfg.name, f"advice {a.advice_id}", why)


def _reopen(w: _Work, request: RequestRec, robot: str, reason: str, location: str = "") -> None:
    if location:
        _move_package(w, request.tag, location)
        request = w.get("requests")[request.request_id]
    failures = request.failures + 1
    package = w.get("packages")[request.tag]
    pickup = package.location if package.location in w.s.locations else request.pickup
    hold = failures >= w.cfg.max_failures
    reopened = replace(request, status=OPEN, robot="", last_robot=robot, failed_at=w.t, failures=failures,
                       reason=reason, pickup=pickup, on_hold=hold or request.on_hold)
    w.put("requests", request.request_id, reopened)
    w.count("failures")
    w.count("reopened")
    w.event("failed", robot, f"request {request.request_id}", reason)
    w.event("reopened", w.cfg.name, f"request {request.request_id}", f"failures {failures}")
    if hold:
        _ask_advice(w, reopened, f"request {request.request_id} (package {request.tag}) failed {failures} times, "
                                 f"last: {reason}. Retry or cancel?", ("retry", "cancel"))
    elif package.location not in w.s.locations:
        where = f"on robot {package.location}" if package.location else "missing"
        _ask_advice(w, reopened, f"package {request.tag} of request {request.request_id} is {where}. "
                                 "Wait for it or cancel?", ("wait", "cancel"))


def _need(w: _Work, m: Message, role: str) -> None:
    if role == "robot":
        if m.sender not in w.cfg.robots:
            raise _Reject("unknown robot", f"{m.kind} from '{m.sender}', which is not a registered robot")
    elif w.session_user(m.sender) is None:
        raise _Reject("not logged in", f"{m.kind} from '{m.sender}', which is not logged in")


def _request_of(w: _Work, m: Message) -> RequestRec:
    rid = int(m.get("request_id"))
    request = w.get("requests").get(rid)
    if request is None:
        raise _Reject("unknown request", f"{m.kind}: unknown request {rid}")
    return request


def _served_by(w: _Work, m: Message, request: RequestRec, statuses: tuple[str, ...]) -> bool:
    """True when `request` is the sender's in one of `statuses`, or open and last served by it (resumed)."""
    if request.status in statuses and request.robot == m.sender:
        return True
    if request.status == OPEN and request.last_robot == m.sender:
        return False        # reopened while the robot was silent; it carries on
    holder = f" by {request.robot}" if request.robot else ""
    raise _Reject("not yours", f"{m.kind}: request {request.request_id} is {request.status}{holder}, "
                               f"not {'/'.join(statuses)} by {m.sender}")


# ---- handlers: each applies a valid message or raises _Reject (leaving no change) ---------

def _on_status(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    robot = w.get("robots")[m.sender]
    if robot.silent:
        w.event("robot_back", m.sender, m.sender, f"after {w.t - (robot.last_heard or 0.0):.1f} s")
    w.put("robots", m.sender, replace(robot, x=float(m.get("x")), y=float(m.get("y")), theta=float(m.get("theta")),
                                      battery=float(m.get("battery")), task=int(m.get("task")), last_heard=w.t,
                                      silent=False, reports=robot.reports + 1))


def _on_requests_query(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    listing = _listing(w)
    w.send("requests", m.sender, open_count=len(listing), requests=listing)


def _on_picked(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    request = _request_of(w, m)
    tag = m.get("tag")
    if tag is not None and int(tag) != request.tag:
        raise _Reject("wrong package", f"picked: package {tag}, but request {request.request_id} is for "
                                       f"package {request.tag}")
    if request.status == PICKED and request.robot == m.sender:
        w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="picked")    # a repeat
        return
    resumed = not _served_by(w, m, request, (CLAIMED,))
    request = replace(request, status=PICKED, robot=m.sender, last_robot=m.sender, picked_at=w.t, on_hold=False,
                      claimed_at=request.claimed_at if not resumed else w.t)
    w.put("requests", request.request_id, request)
    _move_package(w, request.tag, m.sender)
    _close_advice(w, request.request_id, f"picked by {m.sender}")
    w.count("picked")
    w.event("picked", m.sender, f"request {request.request_id}", f"package {request.tag} from {request.pickup}"
            + (" (resumed)" if resumed else ""))
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="picked")
    _notify(w, request, f"package {request.tag} is on its way to {request.destination} with {m.sender}")


def _on_delivered(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    request = _request_of(w, m)
    location = m.get("location") or request.destination
    if location != request.destination:
        raise _Reject("wrong destination", f"delivered: to {location}, but request {request.request_id} goes to "
                                           f"{request.destination}; report failed with the location instead")
    if request.status == DELIVERED and request.last_robot == m.sender:
        w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="delivered")   # a repeat
        return
    _served_by(w, m, request, (PICKED, CLAIMED))
    request = replace(request, status=DELIVERED, robot="", last_robot=m.sender, delivered_at=w.t, on_hold=False,
                      picked_at=request.picked_at if request.picked_at is not None else w.t)
    w.put("requests", request.request_id, request)
    _close_advice(w, request.request_id, f"delivered by {m.sender}")
    package = w.get("packages")[request.tag]
    w.put("packages", request.tag, replace(package, location=request.destination, destination="", located_at=w.t))
    w.count("delivered")
    w.event("delivered", m.sender, f"request {request.request_id}", f"package {request.tag} at {location}")
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="delivered")
    _notify(w, request, f"package {request.tag} has arrived at {request.destination}; please acknowledge")


def _on_failed(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    request = _request_of(w, m)
    location = m.get("location") or ""
    if location and location not in w.s.locations:
        raise _Reject("unknown location", f"failed: unknown location '{location}'")
    if request.status not in (CLAIMED, PICKED) or request.robot != m.sender:
        holder = f" by {request.robot}" if request.robot else ""
        raise _Reject("not yours", f"failed: request {request.request_id} is {request.status}{holder}, "
                                   f"not served by {m.sender}")
    _reopen(w, request, m.sender, str(m.get("reason"))[:200] or "unspecified", location)
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="failed")


def _observations(m: Message) -> tuple[dict[str, float], list[tuple[str, int, float]]]:
    """The report's checks {location: time of the latest look} and sightings [(location, tag,
    time)].  An observation without a time is as old as the message; a location a package
    was seen at was looked at then."""
    checked: dict[str, float] = {}
    for c in m.get("checked"):
        name, when = (c, m.sent_at) if isinstance(c, str) else (c[0], float(c[1]))
        checked[name] = max(when, checked.get(name, -math.inf))
    seen = [(s[0], int(s[1]), float(s[2]) if len(s) > 2 else m.sent_at) for s in m.get("seen")]
    for name, _, when in seen:
        checked[name] = max(when, checked.get(name, -math.inf))
    return checked, seen


def _on_inventory_report(w: _Work, m: Message) -> None:
    """Compare what the robot saw with the registry.  An observation older than the
    registry's last change of a package says nothing about that package (it was
    picked, delivered or reported since), and a package the registry has on board a
    robot is that robot's to account for: it reports the delivery or the failure.  So is
    a claimed package seen near the robot that claimed it: it may be in its gripper."""
    _need(w, m, "robot")
    checked, seen = _observations(m)
    for name in sorted(checked):
        if name not in w.s.locations:
            raise _Reject("unknown location", f"inventory_report: unknown location '{name}'")
    seen_tags = {tag for _, tag, _ in seen}
    at: dict[str, list[int]] = {}
    for package in w.get("packages").values():
        at.setdefault(package.location, []).append(package.tag)

    def discrepancy(kind, location, tag, detail):
        d = Discrepancy(len(w.s.discrepancies) + len(w.discrepancies) + 1, w.t, m.sender, kind, location, tag, detail)
        w.discrepancies.append(d)
        w.count("discrepancies")
        w.event("discrepancy", m.sender, f"{kind} {location}", f"tag {tag}: {detail}")

    for name in sorted(checked):
        for tag in sorted(at.get(name, [])):
            if tag not in seen_tags and w.get("packages")[tag].located_at <= checked[name]:
                discrepancy(MISSING, name, tag, f"package {tag} expected at {name} is not there")
                _move_package(w, tag, "")
                request = w.get("requests").get(w.get("packages")[tag].request_id)
                if request is not None and request.status == OPEN:
                    _ask_advice(w, request, f"package {tag} of request {request.request_id} is missing from "
                                            f"{name}. Wait for it or cancel?", ("wait", "cancel"))
    for name, tag, when in sorted(seen):
        package = w.get("packages").get(tag)
        if package is not None:
            if package.location == w.s.locations[name].owner:
                continue    # acknowledged into the cell, still on its spot until the cell takes it in
            if package.located_at > when or package.location in w.cfg.robots:
                continue    # a sighting from before its last move, or one in a robot's hands
            if _being_picked(w, package, name):
                continue
            if package.location != name:
                others = [t for t in at.get(name, []) if t != tag]
                expected = f"; the registry expects package {others[0]} there" if others else ""
                was = package.location or "an unknown place"
                discrepancy(MISPLACED, name, tag, f"package {tag} seen at {name}, registered at {was}{expected}")
                _move_package(w, tag, name)
        elif tag in w.s.static_tags:
            continue    # a spot, slot, charger or robot tag
        elif w.get("unknown_tags").get(tag) != name:
            discrepancy(UNKNOWN_TAG, name, tag, f"tag {tag} is not in the registry")
            w.put("unknown_tags", tag, name)
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="inventory_report")


def _being_picked(w: _Work, package: PackageRec, location: str) -> bool:
    """Whether the robot that claimed `package` stands within PICKING_RADIUS of `location`
    (by its last status): the package seen there may be in its gripper."""
    request = w.get("requests").get(package.request_id)
    if request is None or request.status != CLAIMED:
        return False
    robot = w.get("robots").get(request.robot)
    if robot is None or robot.x is None or robot.y is None:
        return False
    loc = w.s.locations[location]
    return math.hypot(robot.x - loc.x, robot.y - loc.y) <= PICKING_RADIUS


def _describe_tag(w: _Work, tag: int) -> dict:
    package = w.get("packages").get(tag)
    if package is not None:
        return dict(known=True, object_kind="package", name=package.contents, location=package.location)
    if tag in w.s.static_tags:
        kind, name = w.s.static_tags[tag]
        where = name if kind != "robot" else ""
        return dict(known=True, object_kind=kind, name=name, location=where)
    return dict(known=False, object_kind="unknown", name="", location=w.get("unknown_tags").get(tag, ""))


def _query_sender(w: _Work, m: Message) -> None:
    if m.sender not in w.cfg.robots:
        _need(w, m, "phone")


def _on_tag_query(w: _Work, m: Message) -> None:
    _query_sender(w, m)
    tag = int(m.get("tag"))
    w.send("tag_info", m.sender, tag=tag, **_describe_tag(w, tag))


def _package_fields(w: _Work, tag: int) -> dict:
    package = w.get("packages").get(tag)
    if package is None:
        return dict(known=False, contents="", location="", destination="", request_id=0, status="")
    request = w.get("requests").get(package.request_id)
    return dict(known=True, contents=package.contents, location=package.location, destination=package.destination,
                request_id=package.request_id, status=request.status if request else "")


def _on_package_query(w: _Work, m: Message) -> None:
    _query_sender(w, m)
    tag = int(m.get("tag"))
    w.send("package_info", m.sender, tag=tag, **_package_fields(w, tag))


def _on_login(w: _Work, m: Message) -> None:
    if m.sender in w.cfg.robots:
        raise _Reject("wrong direction", f"login from robot '{m.sender}'")
    user, password = m.get("user"), m.get("password")
    person = w.get("persons").get(user)

    def fail(internal: str, shown: str):
        w.count("failed_logins")
        if person is not None:
            streak = person.failed_streak + 1
            locked = w.t + w.cfg.lock_s if streak >= w.cfg.lock_after else person.locked_until
            w.put("persons", user, replace(person, failed_logins=person.failed_logins + 1, failed_streak=streak,
                                           locked_until=locked))
        w.event("login_failed", m.sender, user, internal)
        if w.may_answer(m.sender):
            w.send("login_failed", m.sender, user=user, reason=shown)
        raise _Reject("failed login", f"login of '{user}' from '{m.sender}': {internal}")

    if person is None:
        fail("unknown user", "invalid user or password")
    if person.locked_until > w.t:
        fail(f"locked until t={person.locked_until:.1f} s after {person.failed_streak} failures",
             f"too many failed logins; try again at t={person.locked_until:.0f} s")
    if not hmac.compare_digest(hash_password(password, bytes.fromhex(person.salt)), person.password_hash):
        fail("wrong password", "invalid user or password")
    previous = w.session_user(m.sender)
    if previous is not None and previous != user:
        other = w.get("persons")[previous]
        w.put("persons", previous, replace(other, session="", presence=OFFLINE))
        w.event("logout", m.sender, previous, f"replaced by {user} on the same phone")
    if person.session and person.session != m.sender:
        w.event("session_moved", m.sender, user, f"from {person.session}")
    w.put("persons", user, replace(person, session=m.sender, presence=AVAILABLE, last_ping=w.t,
                                   logins=person.logins + 1, failed_streak=0, locked_until=-1.0))
    w.count("logins")
    w.event("login", m.sender, user, f"role {person.role}")
    w.send("login_ok", m.sender, user=user, role=person.role)
    for a in w.get("advice").values():
        if not a.choice and not a.asked_user:
            _route_advice(w, a.advice_id)


def _on_ping(w: _Work, m: Message) -> None:
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    person = w.get("persons")[user]
    if person.presence != AVAILABLE:
        w.event("presence", m.sender, user, f"{person.presence} -> {AVAILABLE}")
    w.put("persons", user, replace(person, presence=AVAILABLE, last_ping=w.t))


def _on_logout(w: _Work, m: Message) -> None:
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    w.put("persons", user, replace(w.get("persons")[user], session="", presence=OFFLINE))
    w.event("logout", m.sender, user, "")
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="logout")


def _on_register_package(w: _Work, m: Message) -> None:
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    tag, contents = int(m.get("tag")), m.get("contents")
    location, destination = m.get("location"), m.get("destination")
    if tag in w.s.static_tags:
        kind, name = w.s.static_tags[tag]
        raise _Reject("tag in use", f"register_package: tag {tag} marks {kind} {name}")
    if location not in w.s.locations or w.s.locations[location].kind == "charger":
        raise _Reject("unknown location", f"register_package: unknown location '{location}'")
    if destination and (destination not in w.s.locations or w.s.locations[destination].kind == "charger"):
        raise _Reject("unknown location", f"register_package: unknown destination '{destination}'")
    if destination == location:
        raise _Reject("invalid", f"register_package: destination is the package's own location '{location}'")
    packages = w.get("packages")
    existing = packages.get(tag)
    seen_at = m.get("seen_at")
    if existing is not None and seen_at is not None and existing.location != location \
            and existing.located_at > seen_at:
        # The operator saw it there before the registry last placed it (a delivery, a pick,
        # another person's registration): a late or repeated registration must not move it back.
        raise _Reject("stale", f"register_package: package {tag} was seen at {location} at {seen_at:.1f} s; "
                               f"the registry placed it at {existing.location or 'an unknown place'} since, "
                               f"at {existing.located_at:.1f} s", info_tag=tag)
    for other in packages.values():
        if other.location == location and other.tag != tag:
            raise _Reject("location taken", f"register_package: {location} already holds package {other.tag}")
    if existing is not None:
        request = w.get("requests").get(existing.request_id)
        if request is not None and request.status in ACTIVE:
            if request.pickup == location and request.destination == destination:
                # Someone registered it so already (a supervisor covering the cell): nothing to do.
                raise _Reject("duplicate", f"register_package: package {tag} at {location} already has "
                                           f"{request.status} request {request.request_id} to {destination}",
                              info_tag=tag)
            raise _Reject("active request", f"register_package: package {tag} already has {request.status} "
                                            f"request {request.request_id}")
        w.put("packages", tag, replace(existing, contents=contents, location=location, destination=destination,
                                       located_at=w.t))
        w.event("package_updated", user, f"package {tag}", f"{contents} at {location} -> {destination or '-'}")
    else:
        w.put("packages", tag, PackageRec(tag, contents, location, destination, user, w.t, located_at=w.t))
        w.event("package_registered", user, f"package {tag}", f"{contents} at {location} -> {destination or '-'}")
    if tag in w.get("unknown_tags"):
        w.delete("unknown_tags", tag)
        w.event("tag_identified", user, f"tag {tag}", f"registered as package {contents}")
    if destination:
        _create_request(w, tag, user)
    w.send("package_info", m.sender, tag=tag, **_package_fields(w, tag))


def _on_acknowledge(w: _Work, m: Message) -> None:
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    person = w.get("persons")[user]
    tag = int(m.get("tag"))
    package = w.get("packages").get(tag)
    if package is None:
        raise _Reject("unknown package", f"acknowledge: unknown package {tag}")
    request = w.get("requests").get(package.request_id)
    if request is None or request.status != DELIVERED:
        state = request.status if request else "without a request"
        raise _Reject("not delivered", f"acknowledge: package {tag} is {state}, not delivered")
    if request.acknowledged_by:
        raise _Reject("already acknowledged", f"acknowledge: package {tag} was acknowledged by "
                                              f"{request.acknowledged_by}")
    owner = w.s.locations[request.destination].owner
    if person.role != "supervisor" and person.cell and person.cell != owner:
        raise _Reject("not permitted", f"acknowledge: {user} works at {person.cell}; package {tag} was "
                                       f"delivered to {request.destination} ({owner})")
    w.put("requests", request.request_id, replace(request, acknowledged_by=user, acknowledged_at=w.t))
    # Receipt at a cell's spot means the cell took the package in (paper 3): it is
    # in the cell now, and the spot is free for the next one.
    if w.s.locations[request.destination].kind == "spot" and package.location == request.destination:
        _move_package(w, tag, owner)
    w.count("acknowledged")
    w.event("acknowledged", user, f"request {request.request_id}", f"package {tag} at {request.destination}")
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="acknowledge")


def _fmt_time(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _on_list(w: _Work, m: Message) -> None:
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    supervisor = w.get("persons")[user].role == "supervisor"
    what = m.get("what")
    if what == "packages":
        rows = [f"{p.tag} {p.contents} at {p.location or '?'} -> {p.destination or '-'}"
                for p in w.get("packages").values()]
    elif what == "requests":
        rows = [f"#{r.request_id} {r.status} package {r.tag} {r.pickup} -> {r.destination} robot {r.robot or '-'}"
                for r in w.get("requests").values()]
    elif what == "persons":
        rows = [f"{p.user} {p.role} {p.presence}" + (f" {p.contact}" if supervisor else "")
                for p in w.get("persons").values()]
    elif what == "locations":
        rows = [f"{loc.name} {loc.kind} tag {loc.tag} {loc.owner}".rstrip() for loc in w.s.locations.values()]
    elif what == "discrepancies":
        rows = [f"t={d.time:.1f} {d.kind} {d.location} tag {d.tag}: {d.detail}"
                for d in w.s.discrepancies + tuple(w.discrepancies)]
    else:
        raise _Reject("invalid", f"list: unknown list '{what}'; use one of {', '.join(LIST_KINDS)}")
    w.send("listing", m.sender, what=what, total=len(rows), items=tuple(r[:200] for r in rows[:w.cfg.max_listing]))


def _on_advice(w: _Work, m: Message) -> None:
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    person = w.get("persons")[user]
    aid, choice = int(m.get("advice_id")), m.get("choice")
    a = w.get("advice").get(aid)
    if a is None:
        raise _Reject("unknown advice", f"advice: unknown advice {aid}")
    if a.choice:
        raise _Reject("already answered", f"advice: advice {aid} was answered by {a.answered_by}")
    if person.role != "supervisor" and user != a.asked_user:
        raise _Reject("not permitted", f"advice: {user} was not asked advice {aid}")
    if choice not in a.options:
        raise _Reject("invalid", f"advice: choice '{choice}' is not one of {', '.join(a.options)}")
    w.put("advice", aid, replace(a, choice=choice, answered_by=user, answered_at=w.t))
    w.count("advice_answered")
    w.event("advice_answered", user, f"advice {aid}", choice)
    if aid in w.get("help"):
        _answer_help(w, aid, choice, user)     # the robot decides what its options mean
        w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="advice")
        return
    request = w.get("requests")[a.request_id]
    if choice == "cancel" and request.status in ACTIVE:
        w.put("requests", request.request_id, replace(request, status=CANCELLED, robot="", on_hold=False,
                                                      reason=f"cancelled by {user}"))
        w.count("cancelled")
        w.event("cancelled", user, f"request {request.request_id}", f"advice {aid}")
    elif choice == "retry" and request.status in ACTIVE:
        w.put("requests", request.request_id, replace(request, on_hold=False, failures=0))
        w.event("retry", user, f"request {request.request_id}", f"advice {aid}")
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="advice")


def _answer_help(w: _Work, aid: int, choice: str, by: str, timed_out: bool = False) -> None:
    """Close help request `aid` with `choice` (by an operator, or by the GM on timeout) and tell the robot."""
    h = w.get("help")[aid]
    w.put("help", aid, replace(h, choice=choice, answered_by=by, answered_at=w.t, timed_out=timed_out))
    if timed_out:
        w.count("help_timed_out")
        w.event("help_timed_out", w.cfg.name, f"help {aid}",
                f"no answer in {w.t - h.created_at:.1f} s; chose {choice} for {h.robot}")
    else:
        w.count("help_answered")
        w.event("help_answered", by, f"help {aid}", f"{choice} for {h.robot} after {w.t - h.created_at:.1f} s")
    w.send("help_answer", h.robot, request_id=h.request_id, situation=h.situation, choice=choice, answered_by=by,
           ref_msg_id=h.ref_msg_id)


def _on_help_request(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    rid, situation = int(m.get("request_id")), m.get("situation")
    question, options = m.get("question"), tuple(m.get("options"))
    if rid and rid not in w.get("requests"):
        raise _Reject("unknown request", f"help_request: unknown request {rid}")
    for h in w.get("help").values():
        if not h.choice and (h.robot, h.request_id, h.situation) == (m.sender, rid, situation):
            w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="help_request")   # a repeat: still pending
            return
    aid = w.next_advice
    w.next_advice += 1
    about = f"{situation}" + (f", request {rid}" if rid else "")
    text = f"{m.sender} asks ({about}): {question}"[:msgs.MAX_TEXT]
    w.put("advice", aid, AdviceRec(aid, rid, text, options, w.t))
    w.put("help", aid, HelpRec(aid, m.sender, int(m.msg_id), rid, situation, question, options, w.t))
    w.count("help_requested")
    w.event("help_requested", m.sender, f"help {aid}", f"{about}: {question[:200]} [{', '.join(options)}]")
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="help_request")
    _route_advice(w, aid)


def _on_operator_message(w: _Work, m: Message) -> None:
    if m.sender in w.cfg.robots:
        raise _Reject("wrong direction", f"operator_message from robot '{m.sender}'; a robot answers with "
                                         "operator_reply")
    _need(w, m, "phone")
    user = w.session_user(m.sender)
    robot = m.get("robot")
    if robot is None:
        raise _Reject("invalid", "operator_message: a phone's message needs 'robot'")
    if m.get("user") is not None or m.get("ref") is not None:
        raise _Reject("invalid", "operator_message: a phone's message carries only 'robot' and 'text'")
    if robot not in w.cfg.robots:
        raise _Reject("unknown robot", f"operator_message: unknown robot '{robot}'")
    ref = w.next_ref
    w.next_ref += 1
    text = m.get("text")
    w.put("chats", ref, ChatRec(ref, user, robot, text, w.t))
    w.count("operator_messages")
    w.event("operator_message", user, robot, f"ref {ref}: {text[:200]}")
    w.send("operator_message", robot, text=text, user=user, ref=ref)
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="operator_message")


def _on_operator_reply(w: _Work, m: Message) -> None:
    _need(w, m, "robot")
    ref, text = int(m.get("ref")), m.get("text")
    if m.get("robot") not in (None, m.sender):
        raise _Reject("invalid", f"operator_reply: robot '{m.get('robot')}' is not the sender '{m.sender}'")
    chat = w.get("chats").get(ref)
    if chat is None:
        raise _Reject("unknown ref", f"operator_reply: no operator_message with ref {ref}")
    if chat.robot != m.sender:
        raise _Reject("not yours", f"operator_reply: ref {ref} was sent to {chat.robot}, not {m.sender}")
    person = w.get("persons").get(chat.user)
    if person is None or not person.session:
        raise _Reject("logged out", f"operator_reply: {chat.user} is logged out; the reply to ref {ref} "
                                    "is not delivered")
    w.put("chats", ref, replace(chat, replies=chat.replies + 1, reply=text,
                                replied_at=chat.replied_at if chat.replied_at is not None else w.t))
    w.count("operator_replies")
    w.event("operator_reply", m.sender, chat.user, f"ref {ref}: {text[:200]}")
    w.send("operator_reply", person.session, ref=ref, text=text, robot=m.sender)
    w.send("accepted", m.sender, ref_msg_id=m.msg_id, about="operator_reply")


HANDLERS = {
    "status": _on_status, "requests_query": _on_requests_query, "picked": _on_picked,
    "delivered": _on_delivered, "failed": _on_failed, "inventory_report": _on_inventory_report,
    "tag_query": _on_tag_query, "package_query": _on_package_query, "login": _on_login, "ping": _on_ping,
    "logout": _on_logout, "register_package": _on_register_package, "acknowledge": _on_acknowledge,
    "list": _on_list, "advice": _on_advice, "help_request": _on_help_request,
    "operator_message": _on_operator_message, "operator_reply": _on_operator_reply,
}   # "claim" is resolved after every other message of the step (see _resolve_claims)


def _resolve_claims(w: _Work, claims: list[Message]) -> None:
    """Grant each request to exactly one robot: earliest sent_at, then robot name, then msg_id."""
    claims.sort(key=lambda m: (int(m.get("request_id")), float(m.sent_at), m.sender, int(m.msg_id)))
    for m in claims:
        request = w.get("requests")[int(m.get("request_id"))]
        rid = request.request_id
        if request.status in (CLAIMED, PICKED) and request.robot == m.sender:
            grant = True                                   # a repeat: the grant may have been lost
        elif request.status != OPEN:
            holder = f" by {request.robot}" if request.robot else ""
            _reject(w, m, _Reject("conflict", f"claim: request {rid} is {request.status}{holder}"), reply=False)
            w.send("claim_rejected", m.sender, request_id=rid, reason=f"request {rid} is {request.status}{holder}")
            continue
        elif not serviceable(w, request):
            why = "on hold" if request.on_hold else "waiting for its package to be found"
            _reject(w, m, _Reject("not serviceable", f"claim: request {rid} is {why}"), reply=False)
            w.send("claim_rejected", m.sender, request_id=rid, reason=f"request {rid} is {why}")
            continue
        else:
            grant = True
            request = replace(request, status=CLAIMED, robot=m.sender, claimed_at=w.t)
            w.put("requests", rid, request)
            w.count("claims_granted")
            w.event("claimed", m.sender, f"request {rid}", f"package {request.tag}")
        if grant:
            w.count("accepted")
            w.send("claim_granted", m.sender, request_id=rid, tag=request.tag, pickup=request.pickup,
                   destination=request.destination)


def _reject(w: _Work, m: Any, rejection: _Reject, reply: bool = True) -> None:
    w.count("rejected")
    w.reasons[rejection.category] = w.reasons.get(rejection.category, 0) + 1
    sender = m.sender if isinstance(m, Message) and isinstance(m.sender, str) else "?"
    msg_id = m.msg_id if isinstance(m, Message) and isinstance(m.msg_id, int) else -1
    if not 0 <= msg_id <= msgs.MAX_ID:
        msg_id = -1   # not an id a reply could carry
    sender = sender[:MAX_NAME]
    w.rejections.append((w.t, sender, msg_id, rejection.reason[:300]))
    w.event("rejected", sender, str(getattr(m, "kind", type(m).__name__))[:MAX_NAME], rejection.reason[:300])
    if reply and rejection.info_tag is not None and isinstance(m, Message) and w.may_answer(m.sender):
        w.send("package_info", m.sender, tag=rejection.info_tag, **_package_fields(w, rejection.info_tag))
    elif reply and isinstance(m, Message) and w.may_answer(m.sender) and rejection.category != "failed login":
        about = m.kind if isinstance(m.kind, str) and len(m.kind) <= MAX_NAME else "?"
        w.send("rejected", m.sender, ref_msg_id=msg_id if msg_id >= 0 else 0, about=about,
               reason=rejection.reason[:300])


def _handle(w: _Work, m: Any, claims: list[Message]) -> None:
    problem = validate(m)
    if problem is not None:
        _reject(w, m, _Reject("malformed", f"malformed: {problem}"))
        return
    if m.recipient != w.cfg.name:
        _reject(w, m, _Reject("not for gm", f"{m.kind} addressed to '{m.recipient}', not '{w.cfg.name}'"),
                reply=False)
        return
    if m.kind == "claim":
        try:
            _need(w, m, "robot")
            _request_of(w, m)
        except _Reject as rejection:
            _reject(w, m, rejection)
            return
        claims.append(m)    # counted when resolved
        return
    handler = HANDLERS.get(m.kind)
    if handler is None:
        spec = msgs.SCHEMAS[m.kind]
        _reject(w, m, _Reject("wrong direction", f"{m.kind} travels {spec.direction}; the GM does not accept it"))
        return
    # Handlers check before they change anything; a rejection undoes nothing because nothing was done,
    # except a failed login, which records the failure on purpose.
    try:
        handler(w, m)
    except _Reject as rejection:
        _reject(w, m, rejection)
        return
    w.count("accepted")


def _timeouts(w: _Work) -> None:
    t, cfg = w.t, w.cfg
    for person in list(w.get("persons").values()):
        if person.session and person.presence == AVAILABLE and person.last_ping is not None \
                and t - person.last_ping > cfg.presence_timeout + TIME_EPS:
            w.put("persons", person.user, replace(person, presence=UNAVAILABLE))
            w.event("presence", cfg.name, person.user, f"{AVAILABLE} -> {UNAVAILABLE}: no ping for "
                                                       f"{t - person.last_ping:.1f} s")
    for robot in list(w.get("robots").values()):
        if robot.last_heard is not None and not robot.silent and t - robot.last_heard > cfg.robot_timeout + TIME_EPS:
            w.put("robots", robot.name, replace(robot, silent=True))
            w.event("robot_silent", cfg.name, robot.name, f"no status for {t - robot.last_heard:.1f} s")
    for request in list(w.get("requests").values()):
        if request.status not in (CLAIMED, PICKED):
            continue
        robot = w.get("robots").get(request.robot)
        heard = max(v for v in (robot.last_heard if robot else None, request.claimed_at, request.picked_at)
                    if v is not None)
        if t - heard > cfg.robot_timeout + TIME_EPS:
            _reopen(w, request, request.robot, f"robot {request.robot} silent for {t - heard:.1f} s")
    helps = w.get("help")
    for aid in sorted(helps):
        h = helps[aid]
        if not h.choice and t - h.created_at >= cfg.help_timeout - TIME_EPS:
            a = w.get("advice")[aid]
            w.put("advice", aid, replace(a, choice=h.options[0], answered_by=cfg.name, answered_at=t))
            _answer_help(w, aid, h.options[0], cfg.name, timed_out=True)
    for a in list(w.get("advice").values()):
        if a.choice:
            continue
        asked = w.get("persons").get(a.asked_user)
        if not a.asked_user or asked is None or asked.presence != AVAILABLE:
            if a.asked_user:
                w.put("advice", a.advice_id, replace(a, asked_user="", asked_at=None))
            _route_advice(w, a.advice_id)


def _new_entries(w: _Work, inbox: Any) -> list:
    """The inbox entries after the last seq handled, in seq order; junk entries are rejected once."""
    entries = inbox if isinstance(inbox, tuple) else (() if inbox is None else (inbox,))
    last = w.s.last_seq
    fresh, junk = [], []
    for entry in entries:
        if isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], int) \
                and not isinstance(entry[0], bool):
            if entry[0] > last:
                fresh.append(entry)
        else:
            junk.append(entry)
    before: dict[str, int] = {}
    for fp in w.s.inbox_junk:
        before[fp] = before.get(fp, 0) + 1
    fps = []
    for entry in junk:
        fp = fingerprint(entry)
        fps.append(fp)
        if before.get(fp, 0) > 0:
            before[fp] -= 1
        else:
            w.count("handled")
            _reject(w, entry, _Reject("malformed", f"inbox entry is a {type(entry).__name__}, "
                                                   "not (delivery_seq, Message)"), reply=False)
    w.junk = tuple(sorted(fps))
    fresh.sort(key=lambda e: e[0])
    if fresh and fresh[0][0] > last + 1:
        w.count("missed", fresh[0][0] - last - 1)
    return fresh


def gm_step(config: GMConfig, state: GMState, inbox: Any, t: float) -> tuple[GMState, tuple[Message, ...]]:
    """One GM period: handle the new inbox entries, resolve claims, apply timeouts.

    Returns the next state and the messages sent this step.  Pure: `state` and
    `inbox` are not changed.  Never raises on bad input.
    """
    w = _Work(config, state, float(t))
    fresh = _new_entries(w, inbox)
    claims: list[Message] = []
    seen_ids: set = set()
    for seq, m in fresh:
        if seq in seen_ids:
            w.count("handled")
            _reject(w, m, _Reject("malformed", f"duplicate delivery_seq {seq}"), reply=False)
            continue
        seen_ids.add(seq)
        w.count("handled")
        _handle(w, m, claims)
    _resolve_claims(w, claims)
    _timeouts(w)
    listing = _listing(w)
    if listing != state.listing and config.robots:
        w.send("requests", BROADCAST, open_count=len(listing), requests=listing)
    sent = tuple(w.out)
    w.count("sent", len(sent))
    if len(sent) > config.outbox_capacity:
        w.count("outbox_overflow", len(sent) - config.outbox_capacity)
    new = w.freeze()
    new = replace(new, last_seq=max([state.last_seq] + [seq for seq, _ in fresh]),
                  inbox_junk=w.junk, listing=listing)
    return new, sent


# ---- invariants and metrics --------------------------------------------------------------

def check_invariants(state: GMState) -> list[str]:
    """Violations of the registry's invariants (empty when it is sound).

    No request is ever lost: ids run 1..created without a gap, each has one
    known status, a served one names its robot, a package has at most one live
    request, and every message handled was accepted or rejected.
    """
    problems = []
    ids = sorted(state.requests)
    created = state.counter("created")
    if ids != list(range(1, len(ids) + 1)) or len(ids) != created or state.next_request != created + 1:
        problems.append(f"request ids {ids[:5]}... are not 1..{created}")
    live: dict[int, int] = {}
    for r in state.requests.values():
        if r.status not in STATUSES:
            problems.append(f"request {r.request_id} has unknown status {r.status!r}")
        if r.status in (CLAIMED, PICKED) and not r.robot:
            problems.append(f"request {r.request_id} is {r.status} by no robot")
        if r.status in (OPEN, DELIVERED, CANCELLED) and r.robot:
            problems.append(f"request {r.request_id} is {r.status} but names robot {r.robot}")
        if r.status == DELIVERED and r.delivered_at is None:
            problems.append(f"request {r.request_id} is delivered without a time")
        if r.tag not in state.packages:
            problems.append(f"request {r.request_id} is for unknown package {r.tag}")
        if r.status in ACTIVE:
            if r.tag in live:
                problems.append(f"package {r.tag} has live requests {live[r.tag]} and {r.request_id}")
            live[r.tag] = r.request_id
    handled = state.counter("handled")
    if state.counter("accepted") + state.counter("rejected") != handled:
        problems.append(f"accepted {state.counter('accepted')} + rejected {state.counter('rejected')} "
                        f"!= handled {handled}")
    if state.journal and state.journal[-1].seq != state.next_event - 1:
        problems.append("the journal's last event is not the last one numbered")
    return problems


def _stats(values: list[float], prefix: str) -> dict:
    if not values:
        return {f"{prefix}.min": None, f"{prefix}.mean": None, f"{prefix}.max": None}
    return {f"{prefix}.min": min(values), f"{prefix}.mean": math.fsum(values) / len(values),
            f"{prefix}.max": max(values)}


def gm_metrics(state: GMState) -> dict:
    """Flat dotted metrics of the registry (null where there is nothing to measure)."""
    by_status = {s: 0 for s in STATUSES}
    attend, delivery = [], []
    for r in state.requests.values():
        by_status[r.status] = by_status.get(r.status, 0) + 1
        if r.picked_at is not None:
            attend.append(r.picked_at - r.created_at)
        if r.delivered_at is not None:
            delivery.append(r.delivered_at - r.created_at)
    out = {
        "requests.created": state.counter("created"),
        "requests.delivered": by_status[DELIVERED],
        "requests.open": by_status[OPEN],
        "requests.claimed": by_status[CLAIMED],
        "requests.picked": by_status[PICKED],
        "requests.cancelled": by_status[CANCELLED],
        "requests.failed": state.counter("failures"),
        "requests.acknowledged": state.counter("acknowledged"),
        "gm.logins": state.counter("logins"),
        "gm.failed_logins": state.counter("failed_logins"),
        "gm.rejected": state.counter("rejected"),
        "gm.accepted": state.counter("accepted"),
        "gm.missed": state.counter("missed"),
        "gm.notifications": state.counter("notifications"),
        "gm.advice_asked": state.counter("advice_asked"),
        "inventory.discrepancies": len(state.discrepancies),
    }
    out.update(_stats(attend, "requests.attend_time_s"))
    out.update(_stats(delivery, "requests.delivery_time_s"))
    helps = list(state.help.values())
    answered = [h for h in helps if h.choice and not h.timed_out]
    out["help.requested"] = len(helps)
    out["help.answered"] = len(answered)
    out["help.timed_out"] = sum(1 for h in helps if h.timed_out)
    out["help.pending"] = sum(1 for h in helps if not h.choice)
    out.update(_stats([h.answered_at - h.created_at for h in answered], "help.answer_time_s"))
    out["operator_messages.sent"] = len(state.chats)
    out["operator_messages.answered"] = sum(1 for c in state.chats.values() if c.replies)
    return out


# ---- the LeafSystem ---------------------------------------------------------------------------

class GeneralManager(LeafSystem):
    """The GM agent: a thin shell around `gm_step`; see the module docstring."""

    def __init__(self, scenario, *, period: float = 1.0, db_path: str | None = None,
                 presence_timeout: float = 30.0, robot_timeout: float = 10.0, name: str = GM,
                 peers: Iterable[str] | None = None, outbox_capacity: int = 256, help_timeout: float = 120.0):
        super().__init__()
        self.set_name(name)
        if peers is None:
            peers = [r.name for r in scenario.robots] + [phone_of(op.user) for op in scenario.operators]
        self.config = GMConfig(name=name, period=period, presence_timeout=presence_timeout,
                               robot_timeout=robot_timeout, robots=tuple(r.name for r in scenario.robots),
                               peers=tuple(peers), outbox_capacity=outbox_capacity, help_timeout=help_timeout)
        self.initial = initial_state(scenario, self.config)
        self._inbox = self.DeclareAbstractInputPort("inbox", abstract_value(()))
        self._registry = self.DeclareAbstractState(abstract_value(self.initial))
        self._outbox = self.DeclareAbstractState(abstract_value(Window()))
        self.DeclareStateOutputPort("outbox", self._outbox)
        self.DeclareStateOutputPort("registry", self._registry)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.db_path = db_path
        self._store = None
        if db_path is not None:
            self.DeclareInitializationPublishEvent(self._publish_initial)
            self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _update(self, context, state) -> None:
        inbox = eval_or(self._inbox, context, ())
        current = context.get_abstract_state(self._registry).get_value()
        new, sent = gm_step(self.config, current, inbox, context.get_time())
        state.get_mutable_abstract_state(self._registry).set_value(new)
        if sent:
            outbox = context.get_abstract_state(self._outbox).get_value()
            state.get_mutable_abstract_state(self._outbox).set_value(
                append_window(outbox, sent, self.config.outbox_capacity))

    # Publish events: the only side effects, mirroring the registry to SQLite.
    def _publish_initial(self, context) -> None:
        from troca_drake.gm_store import GmStore
        if self._store is not None:
            self._store.close()
        self._store = GmStore(self.db_path, fresh=True)
        self._store.write(self.registry(context))

    def _publish(self, context) -> None:
        if self._store is None:
            self._publish_initial(context)
        else:
            self._store.write(self.registry(context))

    def registry(self, context) -> GMState:
        return context.get_abstract_state(self._registry).get_value()

    def metrics(self, context) -> dict:
        return gm_metrics(self.registry(context))

    def close(self, context=None) -> None:
        """Write the registry as it stands in `context` (if given) and close the database."""
        if self.db_path is None:
            return
        if context is not None:
            if self._store is None:
                self._publish_initial(context)
            else:
                self._store.write(self.registry(context))
        if self._store is not None:
            self._store.close()
            self._store = None


def add_general_manager(builder, scenario, network, *, db_path: str | None = None, **kwargs) -> GeneralManager:
    """Add the GM and connect it to `network` (which must have the agent "gm")."""
    gm = builder.AddSystem(GeneralManager(scenario, db_path=db_path, **kwargs))
    name = gm.config.name
    builder.Connect(gm.GetOutputPort("outbox"), network.GetInputPort(f"{name}.outbox"))
    builder.Connect(network.GetOutputPort(f"{name}.inbox"), gm.GetInputPort("inbox"))
    return gm
