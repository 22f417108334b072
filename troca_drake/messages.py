"""Messages between the robots, the General Manager and the operators' phones.

Paper section 3: robots reach the General Manager (GM) through network sockets,
operators reach it through a smartphone application that logs in and keeps
pinging, and the GM can start a conversation (a notification, a request for
advice).  Here every such exchange is a frozen `Message` on the deterministic
`Network` system (systems/network.py).

A message body is a tuple of ``(key, value)`` pairs whose values are immutable
(int, float, str, bool, or tuples of them), so a message can sit in a Drake
context, be compared and logged.  Each kind has a schema (`SCHEMAS`): its
fields with their types, and the direction it travels.  `validate(message)`
returns the reason a message is malformed (naming the key or attribute that is
wrong), or None; it never raises.  The schema table is open: `register_kind`
adds a kind (robot <-> robot kinds come later).  docs/protocol.md lists every
kind.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable

# Limits: a message is never unbounded.
MAX_NAME = 64            # agent, user and location names
MAX_TEXT = 1024          # free text (reasons, questions, contents, passwords)
MAX_ITEMS = 256          # items in a tuple-valued field
MAX_ID = 2 ** 63 - 1     # msg_id, tags, request ids

GM = "gm"                # the General Manager's agent name
BROADCAST = "*"          # recipient of a message to every robot

# Who sends a kind.
ROBOT, PHONE, GM_ROLE = "robot", "phone", "gm"


class Window(tuple):
    """A tuple of immutable values, shared rather than copied.

    Drake deep-copies abstract state before each unrestricted update and
    clones port values; a Window of frozen values returns itself from
    ``deepcopy``, so those copies cost nothing.  It is still a tuple.
    """

    __slots__ = ()

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self

    def __reduce__(self):
        return (Window, (tuple(self),))


@dataclass(frozen=True)
class Message:
    """One message: `body` is a tuple of (key, value) pairs, values immutable."""

    msg_id: int
    sender: str
    recipient: str
    kind: str
    body: tuple = ()
    sent_at: float = 0.0

    def get(self, key: str, default: Any = None) -> Any:
        """The value of `key` in the body, or `default`."""
        for pair in self.body:
            if isinstance(pair, tuple) and len(pair) == 2 and pair[0] == key:
                return pair[1]
        return default

    def as_dict(self) -> dict:
        return {k: v for k, v in self.body}

    def __deepcopy__(self, memo):
        # Valid messages hold only immutable values; sharing them is safe.
        return self


# ---- field types -------------------------------------------------------------------

@dataclass(frozen=True)
class FieldType:
    """A value type: `check(value)` returns the problem, or None when the value fits."""

    name: str
    check: Callable[[Any], str | None]


def _short(value: Any) -> str:
    try:
        text = repr(value)
    except Exception:  # a value whose repr raises is still reported
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 40 else text[:37] + "..."


def _int_problem(v) -> str | None:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        return f"must be an integer, got {type(v).__name__} {_short(v)}"
    if not -MAX_ID <= int(v) <= MAX_ID:
        return f"integer out of range: {_short(v)}"
    return None


def _nonneg_int_problem(v) -> str | None:
    problem = _int_problem(v)
    if problem is None and v < 0:
        return f"must be >= 0, got {v}"
    return problem


def _float_problem(v) -> str | None:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return f"must be a number, got {type(v).__name__} {_short(v)}"
    try:
        finite = math.isfinite(v)
    except (OverflowError, TypeError, ValueError):
        finite = False
    if not finite:
        return f"must be finite, got {_short(v)}"
    return None


def _fraction_problem(v) -> str | None:
    problem = _float_problem(v)
    if problem is None and not 0.0 <= v <= 1.0:
        return f"must be in [0, 1], got {v}"
    return problem


def _text_problem(v) -> str | None:
    if not isinstance(v, str):
        return f"must be a string, got {type(v).__name__} {_short(v)}"
    if len(v) > MAX_TEXT:
        return f"string too long ({len(v)} > {MAX_TEXT} characters)"
    return None


def _name_problem(v) -> str | None:
    if not isinstance(v, str):
        return f"must be a string, got {type(v).__name__} {_short(v)}"
    if not v:
        return "must not be empty"
    if len(v) > MAX_NAME:
        return f"name too long ({len(v)} > {MAX_NAME} characters)"
    return None


def _opt_name_problem(v) -> str | None:
    return None if v == "" else _name_problem(v)


def _bool_problem(v) -> str | None:
    return None if isinstance(v, bool) else f"must be true or false, got {type(v).__name__} {_short(v)}"


def _tuple_of(item_check: Callable[[Any], str | None], what: str) -> Callable[[Any], str | None]:
    def check(v) -> str | None:
        if not isinstance(v, tuple):
            return f"must be a tuple of {what}, got {type(v).__name__}"
        if len(v) > MAX_ITEMS:
            return f"too many items ({len(v)} > {MAX_ITEMS})"
        for i, item in enumerate(v):
            problem = item_check(item)
            if problem:
                return f"[{i}] {problem}"
        return None
    return check


def _record(*checks: tuple[str, Callable[[Any], str | None]]) -> Callable[[Any], str | None]:
    def check(v) -> str | None:
        if not isinstance(v, tuple) or len(v) != len(checks):
            return f"must be a tuple ({', '.join(n for n, _ in checks)}), got {_short(v)}"
        for (name, item_check), item in zip(checks, v):
            problem = item_check(item)
            if problem:
                return f"{name} {problem}"
        return None
    return check


# What a robot asking for help (help_request) may be stuck on.
HELP_SITUATIONS = ("pick_failed", "package_missing", "passage_blocked")
MIN_OPTIONS, MAX_OPTIONS = 2, 4


def _situation_problem(v) -> str | None:
    if not isinstance(v, str) or v not in HELP_SITUATIONS:
        return f"must be one of {', '.join(HELP_SITUATIONS)}, got {_short(v)}"
    return None


def _options_problem(v) -> str | None:
    problem = _tuple_of(_name_problem, "names")(v)
    if problem:
        return problem
    if not MIN_OPTIONS <= len(v) <= MAX_OPTIONS:
        return f"must hold {MIN_OPTIONS} to {MAX_OPTIONS} options, got {len(v)}"
    if len(set(v)) != len(v):
        return f"must hold distinct names, got {_short(v)}"
    return None


INT = FieldType("int", _int_problem)
COUNT = FieldType("int >= 0", _nonneg_int_problem)
FLOAT = FieldType("float", _float_problem)
FRACTION = FieldType("float in [0, 1]", _fraction_problem)
TEXT = FieldType("str", _text_problem)
NAME = FieldType("name", _name_problem)
OPT_NAME = FieldType("name or ''", _opt_name_problem)
BOOL = FieldType("bool", _bool_problem)
NAMES = FieldType("tuple[name]", _tuple_of(_name_problem, "names"))
SITUATION = FieldType("situation", _situation_problem)
OPTIONS = FieldType("tuple[name], 2..4 distinct", _options_problem)
TEXTS = FieldType("tuple[str]", _tuple_of(_text_problem, "strings"))


def _observation(*checks: tuple[str, Callable[[Any], str | None]]) -> Callable[[Any], str | None]:
    """A record of `checks`, optionally followed by the time it was observed (s): a
    report may carry observations some seconds old, and the GM must not let one
    overrule a registry change made after it."""
    short, timed = _record(*checks), _record(*checks, ("time", _float_problem))
    bare = len(checks) == 1 and checks[0][1]

    def check(v) -> str | None:
        if isinstance(v, tuple) and len(v) == len(checks) + 1:
            return timed(v)
        if bare and not isinstance(v, tuple):
            return bare(v)
        return short(v)
    return check


CHECKS = FieldType("tuple[name | (name, time)]", _tuple_of(_observation(("location", _name_problem)),
                                                          "location names or (location, time) pairs"))
SIGHTINGS = FieldType("tuple[(location, tag[, time])]",
                      _tuple_of(_observation(("location", _name_problem), ("tag", _nonneg_int_problem)),
                                "(location, tag) pairs or (location, tag, time) triples"))
# One open request as the GM lists it: (request_id, tag, pickup, destination, created_at).
REQUEST_RECORD = ("request_id", "tag", "pickup", "destination", "created_at")
REQUEST_LIST = FieldType("tuple[(request_id, tag, pickup, destination, created_at)]",
                         _tuple_of(_record(("request_id", _nonneg_int_problem), ("tag", _nonneg_int_problem),
                                           ("pickup", _name_problem), ("destination", _name_problem),
                                           ("created_at", _float_problem)), "request records"))


@dataclass(frozen=True)
class Field:
    name: str
    type: FieldType
    required: bool = True
    doc: str = ""


@dataclass(frozen=True)
class KindSpec:
    """The schema of one message kind."""

    kind: str
    senders: tuple[str, ...]     # roles that may send it: "robot", "phone", "gm"
    to: tuple[str, ...]          # roles it is addressed to
    fields: tuple[Field, ...]
    doc: str = ""

    @property
    def direction(self) -> str:
        return f"{'|'.join(self.senders)} -> {'|'.join(self.to)}"


SCHEMAS: dict[str, KindSpec] = {}


# A verdict is a pure function of an immutable message, and the robots read a window of the
# same message objects every cycle: verdicts are kept by the message's identity.  An entry
# holds its message, so the id cannot be reused while it is kept.
_VERDICTS: dict[int, tuple[Message, str | None]] = {}
_VERDICTS_MAX = 1024


def register_kind(spec: KindSpec) -> KindSpec:
    """Add a message kind to the schema table (for example robot <-> robot kinds)."""
    if spec.kind in SCHEMAS and SCHEMAS[spec.kind] != spec:
        raise ValueError(f"message kind {spec.kind!r} is already registered with another schema")
    names = [f.name for f in spec.fields]
    if len(set(names)) != len(names):
        raise ValueError(f"message kind {spec.kind!r} has duplicate field names")
    SCHEMAS[spec.kind] = spec
    _VERDICTS.clear()      # a message of a kind unknown until now may be valid now
    return spec


def _kind(kind, senders, to, doc, *fields) -> None:
    register_kind(KindSpec(kind, senders, to, tuple(fields), doc))


R, P, G = (ROBOT,), (PHONE,), (GM_ROLE,)
RP = (ROBOT, PHONE)

# ---- robot <-> GM ----
_kind("status", R, G, "The robot's periodic report; silence beyond the GM's timeout reopens its requests.",
      Field("x", FLOAT, doc="m, map frame"), Field("y", FLOAT, doc="m"), Field("theta", FLOAT, doc="rad"),
      Field("battery", FRACTION, doc="state of charge"),
      Field("task", COUNT, doc="the request it serves, 0 for none"))
_kind("requests_query", R, G, "Ask for the open, serviceable requests.")
_kind("requests", G, R, "The open serviceable requests; the Transportation drive reads open_count.",
      Field("open_count", COUNT), Field("requests", REQUEST_LIST))
_kind("claim", R, G, "Ask to serve a request.", Field("request_id", COUNT))
_kind("claim_granted", G, R, "The request is this robot's.",
      Field("request_id", COUNT), Field("tag", COUNT), Field("pickup", NAME), Field("destination", NAME))
_kind("claim_rejected", G, R, "The request is not this robot's.",
      Field("request_id", COUNT), Field("reason", TEXT))
_kind("picked", R, G, "The robot holds the request's package.",
      Field("request_id", COUNT), Field("tag", COUNT, required=False))
_kind("delivered", R, G, "The package stands at the request's destination.",
      Field("request_id", COUNT), Field("location", OPT_NAME, required=False))
_kind("failed", R, G, "The robot gives the request up; the GM reopens it.",
      Field("request_id", COUNT), Field("reason", TEXT),
      Field("location", OPT_NAME, required=False, doc="where the package now stands, '' if unchanged"))
_kind("inventory_report", R, G, "What the robot saw at the locations it checked (paper 3, Warehouse Inventory).",
      Field("checked", CHECKS, doc="locations looked at, each optionally with the time it was looked at"),
      Field("seen", SIGHTINGS, doc="(location, tag) of each package tag seen, optionally with the time seen"))
_kind("tag_query", RP, G, "What does this AR tag mark?", Field("tag", COUNT))
_kind("tag_info", G, RP, "The object an AR tag marks.",
      Field("tag", COUNT), Field("known", BOOL), Field("object_kind", TEXT),
      Field("name", TEXT), Field("location", TEXT))
_kind("package_query", RP, G, "What is known of this package?", Field("tag", COUNT))
_kind("package_info", G, RP, "A package's registry entry and its latest request.",
      Field("tag", COUNT), Field("known", BOOL), Field("contents", TEXT), Field("location", TEXT),
      Field("destination", TEXT), Field("request_id", COUNT), Field("status", TEXT))

# ---- phone <-> GM ----
_kind("login", P, G, "Log an operator in from this phone.", Field("user", NAME), Field("password", TEXT))
_kind("login_ok", G, P, "Logged in.", Field("user", NAME), Field("role", NAME))
_kind("login_failed", G, P, "Not logged in.", Field("user", TEXT), Field("reason", TEXT))
_kind("ping", P, G, "The phone is still here (paper 3: the app keeps pinging).")
_kind("logout", P, G, "End this phone's session.")
_kind("register_package", P, G, "Register a package (or point out the destination of a known one).",
      Field("tag", COUNT), Field("contents", TEXT), Field("location", NAME),
      Field("destination", OPT_NAME, doc="'' for none; otherwise a transport request is created"),
      Field("seen_at", FLOAT, required=False,
            doc="s, when the operator saw it there; a registry that has placed it elsewhere since "
                "refuses it as stale and answers package_info"))
_kind("acknowledge", P, G, "Receipt of a delivered package at the operator's cell.", Field("tag", COUNT))
_kind("list", P, G, "List a part of the registry.",
      Field("what", NAME, doc="packages, requests, persons, locations or discrepancies"))
_kind("listing", G, P, "The rows asked for, as text, at most max_listing of them.",
      Field("what", NAME), Field("total", COUNT), Field("items", TEXTS))
_kind("notification", G, P, "A delivery is coming to, or has arrived at, the operator's cell.",
      Field("text", TEXT), Field("request_id", COUNT), Field("tag", COUNT))
_kind("advice_request", G, P, "The GM asks a person to decide what it cannot decide itself.",
      Field("advice_id", COUNT), Field("request_id", COUNT), Field("question", TEXT), Field("options", NAMES),
      Field("robot", NAME, required=False, doc="the robot asking, when this relays its help_request"))
_kind("advice", P, G, "The answer to an advice_request.", Field("advice_id", COUNT), Field("choice", NAME))

# ---- robot <-> operator, through the GM (paper 3: "communication with human operators in order to
# solve problems") ----
_kind("help_request", R, G, "The robot asks a person to choose what it should do; the GM relays it as advice.",
      Field("request_id", COUNT, doc="the request it concerns, 0 for none"),
      Field("situation", SITUATION, doc="pick_failed, package_missing or passage_blocked"),
      Field("question", TEXT), Field("options", OPTIONS, doc="2 to 4 distinct choices, the first the default"))
_kind("help_answer", G, R, "The choice made on a help_request, by an operator or by the GM on timeout.",
      Field("request_id", COUNT), Field("situation", SITUATION), Field("choice", NAME),
      Field("answered_by", NAME, doc="the operator's user name, or 'gm' when nobody answered in time"),
      Field("ref_msg_id", COUNT, doc="the msg_id of the help_request answered"))
_kind("operator_message", (PHONE, GM_ROLE), (GM_ROLE, ROBOT),
      "An operator writes to a robot: phone -> gm carries robot and text; gm -> robot carries user, text, ref.",
      Field("robot", NAME, required=False, doc="phone -> gm: the robot written to"),
      Field("text", TEXT),
      Field("user", NAME, required=False, doc="gm -> robot: the operator who wrote"),
      Field("ref", COUNT, required=False, doc="gm -> robot: the id the robot quotes in its operator_reply"))
_kind("operator_reply", (ROBOT, GM_ROLE), (GM_ROLE, PHONE),
      "A robot answers an operator_message: robot -> gm carries ref and text; gm -> phone adds robot.",
      Field("ref", COUNT, doc="the ref of the operator_message answered"), Field("text", TEXT),
      Field("robot", NAME, required=False, doc="gm -> phone: the robot that answers"))

# ---- GM -> anyone ----
_kind("accepted", G, RP, "The message ref_msg_id was applied.",
      Field("ref_msg_id", COUNT), Field("about", NAME))
_kind("rejected", G, RP, "The message ref_msg_id was refused, and why.",
      Field("ref_msg_id", COUNT), Field("about", TEXT), Field("reason", TEXT))


def validate(message: Any) -> str | None:
    """Why `message` is malformed (naming the attribute or key), or None. Never raises."""
    hit = _VERDICTS.get(id(message))
    if hit is not None and hit[0] is message:
        return hit[1]
    try:
        verdict = _validate(message)
    except Exception as error:  # a value whose comparison or repr misbehaves
        verdict = f"cannot be checked: {type(error).__name__}"
    if type(message) is Message:
        if len(_VERDICTS) >= _VERDICTS_MAX:
            _VERDICTS.clear()
        _VERDICTS[id(message)] = (message, verdict)
    return verdict


def _validate(m: Any) -> str | None:
    if not isinstance(m, Message):
        return f"not a Message but {type(m).__name__}"
    problem = _nonneg_int_problem(m.msg_id)
    if problem:
        return f"msg_id {problem}"
    for attr in ("sender", "recipient"):
        problem = _name_problem(getattr(m, attr))
        if problem:
            return f"{attr} {problem}"
    problem = _float_problem(m.sent_at)
    if problem:
        return f"sent_at {problem}"
    if not isinstance(m.kind, str):
        return f"kind must be a string, got {type(m.kind).__name__}"
    spec = SCHEMAS.get(m.kind)
    if spec is None:
        return f"unknown kind {_short(m.kind)}"
    if not isinstance(m.body, tuple):
        return f"{m.kind}: body must be a tuple of (key, value) pairs, got {type(m.body).__name__}"
    seen: set[str] = set()
    fields = {f.name: f for f in spec.fields}
    for i, pair in enumerate(m.body):
        if not isinstance(pair, tuple) or len(pair) != 2 or not isinstance(pair[0], str):
            return f"{m.kind}: body[{i}] must be a (key, value) pair with a string key"
        key, value = pair
        if key in seen:
            return f"{m.kind}: duplicate key {_short(key)}"
        seen.add(key)
        field = fields.get(key)
        if field is None:
            return f"{m.kind}: unexpected key {_short(key)}"
        problem = field.type.check(value)
        if problem:
            return f"{m.kind}: {key} {problem}"
    for field in spec.fields:
        if field.required and field.name not in seen:
            return f"{m.kind}: missing key '{field.name}'"
    return None


def make(kind: str, sender: str, recipient: str, msg_id: int, sent_at: float, **fields) -> Message:
    """A message of `kind` with the body in schema order (unknown kinds raise KeyError)."""
    spec = SCHEMAS[kind]
    order = [f.name for f in spec.fields]
    extra = [k for k in fields if k not in order]
    if extra:
        raise ValueError(f"{kind}: unexpected fields {extra}")
    body = tuple((name, fields[name]) for name in order if name in fields)
    return Message(int(msg_id), sender, recipient, kind, body, float(sent_at))


# ---- constructors, one per kind ------------------------------------------------------
# Each takes (sender, recipient, msg_id, sent_at) then the kind's fields.

def status(sender, recipient, msg_id, sent_at, x, y, theta, battery, task=0):
    return make("status", sender, recipient, msg_id, sent_at, x=float(x), y=float(y), theta=float(theta),
                battery=float(battery), task=int(task))


def requests_query(sender, recipient, msg_id, sent_at):
    return make("requests_query", sender, recipient, msg_id, sent_at)


def requests(sender, recipient, msg_id, sent_at, open_requests):
    records = tuple(tuple(r) for r in open_requests)
    return make("requests", sender, recipient, msg_id, sent_at, open_count=len(records), requests=records)


def claim(sender, recipient, msg_id, sent_at, request_id):
    return make("claim", sender, recipient, msg_id, sent_at, request_id=int(request_id))


def claim_granted(sender, recipient, msg_id, sent_at, request_id, tag, pickup, destination):
    return make("claim_granted", sender, recipient, msg_id, sent_at, request_id=int(request_id), tag=int(tag),
                pickup=pickup, destination=destination)


def claim_rejected(sender, recipient, msg_id, sent_at, request_id, reason):
    return make("claim_rejected", sender, recipient, msg_id, sent_at, request_id=int(request_id), reason=reason)


def picked(sender, recipient, msg_id, sent_at, request_id, tag=None):
    extra = {} if tag is None else {"tag": int(tag)}
    return make("picked", sender, recipient, msg_id, sent_at, request_id=int(request_id), **extra)


def delivered(sender, recipient, msg_id, sent_at, request_id, location=None):
    extra = {} if location is None else {"location": location}
    return make("delivered", sender, recipient, msg_id, sent_at, request_id=int(request_id), **extra)


def failed(sender, recipient, msg_id, sent_at, request_id, reason, location=None):
    extra = {} if location is None else {"location": location}
    return make("failed", sender, recipient, msg_id, sent_at, request_id=int(request_id), reason=reason, **extra)


def inventory_report(sender, recipient, msg_id, sent_at, checked, seen):
    return make("inventory_report", sender, recipient, msg_id, sent_at, checked=tuple(checked),
                seen=tuple((s[0], int(s[1])) + tuple(float(x) for x in s[2:]) for s in seen))


def tag_query(sender, recipient, msg_id, sent_at, tag):
    return make("tag_query", sender, recipient, msg_id, sent_at, tag=int(tag))


def tag_info(sender, recipient, msg_id, sent_at, tag, known, object_kind, name, location):
    return make("tag_info", sender, recipient, msg_id, sent_at, tag=int(tag), known=bool(known),
                object_kind=object_kind, name=name, location=location)


def package_query(sender, recipient, msg_id, sent_at, tag):
    return make("package_query", sender, recipient, msg_id, sent_at, tag=int(tag))


def package_info(sender, recipient, msg_id, sent_at, tag, known, contents, location, destination,
                 request_id, status):
    return make("package_info", sender, recipient, msg_id, sent_at, tag=int(tag), known=bool(known),
                contents=contents, location=location, destination=destination, request_id=int(request_id),
                status=status)


def login(sender, recipient, msg_id, sent_at, user, password):
    return make("login", sender, recipient, msg_id, sent_at, user=user, password=password)


def login_ok(sender, recipient, msg_id, sent_at, user, role):
    return make("login_ok", sender, recipient, msg_id, sent_at, user=user, role=role)


def login_failed(sender, recipient, msg_id, sent_at, user, reason):
    return make("login_failed", sender, recipient, msg_id, sent_at, user=user, reason=reason)


def ping(sender, recipient, msg_id, sent_at):
    return make("ping", sender, recipient, msg_id, sent_at)


def logout(sender, recipient, msg_id, sent_at):
    return make("logout", sender, recipient, msg_id, sent_at)


def register_package(sender, recipient, msg_id, sent_at, tag, contents, location, destination="", seen_at=None):
    extra = {} if seen_at is None else {"seen_at": float(seen_at)}
    return make("register_package", sender, recipient, msg_id, sent_at, tag=int(tag), contents=contents,
                location=location, destination=destination, **extra)


def acknowledge(sender, recipient, msg_id, sent_at, tag):
    return make("acknowledge", sender, recipient, msg_id, sent_at, tag=int(tag))


def list_query(sender, recipient, msg_id, sent_at, what):
    return make("list", sender, recipient, msg_id, sent_at, what=what)


def listing(sender, recipient, msg_id, sent_at, what, total, items):
    return make("listing", sender, recipient, msg_id, sent_at, what=what, total=int(total), items=tuple(items))


def notification(sender, recipient, msg_id, sent_at, text, request_id, tag):
    return make("notification", sender, recipient, msg_id, sent_at, text=text, request_id=int(request_id),
                tag=int(tag))


def advice_request(sender, recipient, msg_id, sent_at, advice_id, request_id, question, options, robot=None):
    extra = {} if robot is None else {"robot": robot}
    return make("advice_request", sender, recipient, msg_id, sent_at, advice_id=int(advice_id),
                request_id=int(request_id), question=question, options=tuple(options), **extra)


def advice(sender, recipient, msg_id, sent_at, advice_id, choice):
    return make("advice", sender, recipient, msg_id, sent_at, advice_id=int(advice_id), choice=choice)


def help_request(sender, recipient, msg_id, sent_at, request_id, situation, question, options):
    return make("help_request", sender, recipient, msg_id, sent_at, request_id=int(request_id), situation=situation,
                question=question, options=tuple(options))


def help_answer(sender, recipient, msg_id, sent_at, request_id, situation, choice, answered_by, ref_msg_id):
    return make("help_answer", sender, recipient, msg_id, sent_at, request_id=int(request_id), situation=situation,
                choice=choice, answered_by=answered_by, ref_msg_id=int(ref_msg_id))


def operator_message(sender, recipient, msg_id, sent_at, robot=None, text="", user=None, ref=None):
    """phone -> gm: operator_message(phone, "gm", id, t, robot, text); gm -> robot: text, user and ref."""
    extra = {k: v for k, v in (("robot", robot), ("user", user)) if v is not None}
    if ref is not None:
        extra["ref"] = int(ref)
    return make("operator_message", sender, recipient, msg_id, sent_at, text=text, **extra)


def operator_reply(sender, recipient, msg_id, sent_at, ref, text, robot=None):
    """robot -> gm: operator_reply(robot, "gm", id, t, ref, text); gm -> phone adds robot."""
    extra = {} if robot is None else {"robot": robot}
    return make("operator_reply", sender, recipient, msg_id, sent_at, ref=int(ref), text=text, **extra)


def accepted(sender, recipient, msg_id, sent_at, ref_msg_id, about):
    return make("accepted", sender, recipient, msg_id, sent_at, ref_msg_id=int(ref_msg_id), about=about)


def rejected(sender, recipient, msg_id, sent_at, ref_msg_id, about, reason):
    return make("rejected", sender, recipient, msg_id, sent_at, ref_msg_id=int(ref_msg_id), about=about,
                reason=reason)


# Kind name -> constructor (the `list` kind's constructor is list_query).
CONSTRUCTORS: dict[str, Callable[..., Message]] = {
    name: globals()[name] for name in SCHEMAS if name != "list"}
CONSTRUCTORS["list"] = list_query


def fingerprint(value: Any) -> str:
    """A deterministic, bounded identity for a value that is not a valid message.

    Used to count junk on a port once however long it stays there: the type,
    the length and a CRC of the repr with memory addresses removed.
    """
    import re
    import zlib
    try:
        text = repr(value)
    except Exception:
        text = "<repr failed>"
    text = re.sub(r" at 0x[0-9a-fA-F]+", "", text)
    kind = f"{type(value).__module__}.{type(value).__qualname__}"
    return f"{kind}:{len(text)}:{zlib.crc32(text.encode('utf-8', 'replace')):08x}"


def append_window(window: tuple, items, capacity: int) -> Window:
    """`window` with `items` appended, keeping the most recent `capacity` entries."""
    items = tuple(items)
    if not items:
        return window if isinstance(window, Window) else Window(window)
    merged = tuple(window) + items
    return Window(merged[-capacity:] if capacity > 0 else merged)
