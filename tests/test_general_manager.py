"""The General Manager: messages, registry rules (pure gm_step), the LeafSystem, SQLite and fuzzing."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from troca_drake import messages as M
from troca_drake.messages import SCHEMAS, Message, validate
from troca_drake.systems import general_manager as gmm
from troca_drake.systems.general_manager import (CANCELLED, CLAIMED, DELIVERED, OPEN, GMConfig, check_invariants,
                                                 gm_metrics, gm_step, initial_state, operator_password)

OPERATORS = """
operators:
  - {user: alice, role: operator, contact: "+55 19 1111", cell: cell_a}
  - {user: bob, role: supervisor, contact: bob@factory.example, cell: ""}
"""
ROBOTS = ("troca_1", "troca_2")


@pytest.fixture(scope="module")
def scenario(one_cell_text):
    from troca_drake.scenario import load_scenario
    text = one_cell_text + OPERATORS
    s = load_scenario(data=text)
    # A second robot for claim conflicts (registry only; never simulated here).
    second = replace(s.robots[0], name="troca_2", tag=41, pose=[6.0, 7.0, 0.0])
    s.robots.append(second)
    return s


@pytest.fixture(scope="module")
def config():
    return GMConfig(robots=ROBOTS, peers=ROBOTS + ("phone.alice", "phone.bob"))


@pytest.fixture(scope="module")
def s0(scenario, config):
    return initial_state(scenario, config)


class Driver:
    """Feeds gm_step one message list per step, numbering delivery seqs and msg ids."""

    def __init__(self, config, state, t=0.0):
        self.config, self.state, self.t = config, state, t
        self.seq = 0
        self.ids: dict[str, int] = {}
        self.out: list[Message] = []

    def msg(self, ctor, sender, *args, sent_at=None, **kw):
        self.ids[sender] = self.ids.get(sender, 0) + 1
        return ctor(sender, "gm", self.ids[sender], self.t if sent_at is None else sent_at, *args, **kw)

    def step(self, *messages, dt=1.0):
        self.t += dt
        entries = []
        for m in messages:
            self.seq += 1
            entries.append((self.seq, m))
        self.state, sent = gm_step(self.config, self.state, tuple(entries), self.t)
        self.out = list(sent)
        assert check_invariants(self.state) == []
        return self.out

    def to(self, recipient, kind=None):
        return [m for m in self.out if m.recipient == recipient and (kind is None or m.kind == kind)]

    def login(self, user, password=None):
        pw = password if password is not None else operator_password(self.seed, user)
        return self.step(self.msg(M.login, f"phone.{user}", user, pw))


@pytest.fixture
def d(config, s0, scenario):
    driver = Driver(config, s0)
    driver.seed = scenario.seed
    return driver


# ---- messages ------------------------------------------------------------------------------

def _example(field_type):
    examples = {"int": 3, "int >= 0": 3, "float": 1.5, "float in [0, 1]": 0.5, "str": "text", "name": "a_in",
                "name or ''": "a_out", "bool": True, "tuple[name]": ("a_in",), "tuple[str]": ("x",),
                "tuple[(location, tag[, time])]": (("a_in", 200), ("a_in", 201, 0.5)),
                "tuple[name | (name, time)]": ("a_in", ("a_out", 0.5)), "situation": "pick_failed",
                "tuple[name], 2..4 distinct": ("retry", "skip")}
    if field_type.name.startswith("tuple[(request_id"):
        return ((1, 200, "a_in", "a_out", 0.0),)
    return examples[field_type.name]


def _wrong(field_type):
    return {"str": 5, "tuple[str]": "x", "tuple[name]": ("",), "bool": 1, "name": "", "name or ''": 7,
            "float in [0, 1]": 1.5, "float": math.nan, "int": 1.0, "int >= 0": -1,
            "tuple[name | (name, time)]": (("a_in", "noon"),),
            "tuple[(location, tag[, time])]": (("a_in", 200, math.inf),)}.get(field_type.name, ("bad",))


# The GM protocol's own kinds (those with a constructor in messages.py); kinds that
# other modules register (e.g. the baseline's robot-to-robot traffic) are tested there.
@pytest.mark.parametrize("kind", sorted(M.CONSTRUCTORS))
def test_every_kind_valid_and_invalid(kind):
    spec = SCHEMAS[kind]
    fields = {f.name: _example(f.type) for f in spec.fields}
    good = M.make(kind, "troca_1", "gm", 1, 0.5, **fields)
    assert validate(good) is None
    assert good.get(spec.fields[0].name) == fields[spec.fields[0].name] if spec.fields else good.body == ()
    # The kind's constructor builds the same message.
    ctor = M.CONSTRUCTORS[kind]
    args = [fields[f.name] for f in spec.fields]
    if kind == "requests":
        args = [fields["requests"]]
    assert validate(ctor("troca_1", "gm", 1, 0.5, *args)) is None
    # An extra key, a missing key and a wrong type are each named.
    extra = replace(good, body=good.body + (("surprise", 1),))
    assert "unexpected key 'surprise'" in validate(extra)
    for f in spec.fields:
        if f.required:
            missing = replace(good, body=tuple(p for p in good.body if p[0] != f.name))
            assert f"missing key '{f.name}'" in validate(missing)
        wrong = replace(good, body=tuple((k, _wrong(f.type) if k == f.name else v) for k, v in good.body))
        assert validate(wrong) is not None and f.name in validate(wrong)


@pytest.mark.parametrize("bad, words", [
    ("not a message", "not a Message"),
    (Message(-1, "a", "gm", "ping"), "msg_id"),
    (Message(True, "a", "gm", "ping"), "msg_id"),
    (Message(1, "", "gm", "ping"), "sender"),
    (Message(1, "a", "x" * 65, "ping"), "recipient"),
    (Message(1, "a", "gm", "ping", (), math.nan), "sent_at"),
    (Message(1, "a", "gm", "teleport"), "unknown kind"),
    (Message(1, "a", "gm", "ping", [("k", 1)]), "body must be a tuple"),
    (Message(1, "a", "gm", "claim", (("request_id", 1), ("request_id", 2))), "duplicate key"),
    (Message(1, "a", "gm", "claim", ((1, 1),)), "string key"),
    (Message(1, "a", "gm", "login", (("user", "u"), ("password", "p" * 5000))), "too long"),
    (Message(1, "a", "gm", "status", (("x", 1.0), ("y", math.inf), ("theta", 0.0), ("battery", 0.5),
                                       ("task", 0))), "y must be finite"),
])
def test_malformed_messages_are_named(bad, words):
    assert words in validate(bad)


def test_a_verdict_is_kept_per_message_object_and_dropped_when_a_kind_is_registered():
    """validate keeps each message object's verdict (robots re-read a window of the same messages
    every cycle); the same malformed object is rejected every time, an equal object is judged on
    its own, and registering a kind forgets verdicts, so a message of a kind unknown until then is
    judged again."""
    bad = Message(1, "a", "gm", "status", (("x", 1.0), ("y", math.inf), ("theta", 0.0), ("battery", 0.5),
                                           ("task", 0)))
    assert validate(bad) == validate(bad) and "y must be finite" in validate(bad)
    good = M.make("status", "troca_1", "gm", 2, 0.0, x=1.0, y=2.0, theta=0.0, battery=0.5, task=0)
    assert validate(good) is None and validate(replace(good)) is None
    early = Message(3, "troca_1", "troca_2", "pass_by", (("until", 3.0),), 0.0)
    assert "kind" in validate(early)
    try:
        M.register_kind(M.KindSpec("pass_by", ("robot",), ("robot",), (M.Field("until", M.FLOAT),), "robot <-> robot"))
        assert validate(early) is None
    finally:
        SCHEMAS.pop("pass_by", None)
        M._VERDICTS.clear()


def test_schema_table_is_open():
    spec = M.KindSpec("yield_way", ("robot",), ("robot",), (M.Field("until", M.FLOAT),), "robot <-> robot")
    try:
        M.register_kind(spec)
        assert validate(M.make("yield_way", "troca_1", "troca_2", 1, 0.0, until=3.0)) is None
        with pytest.raises(ValueError):
            M.register_kind(replace(spec, fields=()))
    finally:
        SCHEMAS.pop("yield_way", None)


# ---- authentication, roles and presence --------------------------------------------------------

def test_passwords_are_derived_and_only_hashed(scenario, s0):
    pw = operator_password(scenario.seed, "alice")
    assert pw == operator_password(scenario.seed, "alice") != operator_password(scenario.seed + 1, "alice")
    alice = s0.persons["alice"]
    assert pw not in repr(s0) and len(alice.password_hash) == 64 and alice.salt


def test_login_wrong_password_and_lockout(d):
    d.login("alice", "guess")
    assert d.to("phone.alice", "login_failed")[0].get("reason") == "invalid user or password"
    assert d.state.counter("failed_logins") == 1 and d.state.persons["alice"].presence == "offline"
    d.step(d.msg(M.login, "phone.alice", "mallory", "x"))
    assert d.state.counter("failed_logins") == 2
    for _ in range(4):
        d.login("alice", "guess")
    assert d.state.persons["alice"].locked_until > d.t
    d.login("alice")  # the right password, but locked
    assert "too many failed logins" in d.to("phone.alice", "login_failed")[0].get("reason")
    d.t += 61
    d.login("alice")
    assert d.to("phone.alice", "login_ok") and d.state.persons["alice"].presence == "available"
    assert gm_metrics(d.state)["gm.logins"] == 1 and gm_metrics(d.state)["gm.failed_logins"] == 7
    assert not any("guess" in e.detail for e in d.state.journal)


def test_only_logged_in_operators_register_and_acknowledge(d):
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S2"))
    assert "not logged in" in d.to("phone.alice", "rejected")[0].get("reason")
    assert 300 not in d.state.packages
    d.login("alice")
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S2"))
    info = d.to("phone.alice", "package_info")[0]
    assert info.get("known") and info.get("status") == OPEN and d.state.counter("created") == 3
    # A tag that marks a spot, an unknown location and an occupied location are refused.
    for args, words in (((1, "x", "a_out", ""), "marks spot a_in"), ((301, "x", "nowhere", ""), "unknown location"),
                        ((301, "x", "a_in", ""), "already holds package 200")):
        d.step(d.msg(M.register_package, "phone.alice", *args))
        assert words in d.to("phone.alice", "rejected")[0].get("reason")
    # Acknowledge only what was delivered.
    d.step(d.msg(M.acknowledge, "phone.alice", 300))
    assert "not delivered" in d.to("phone.alice", "rejected")[0].get("reason")


def test_roles_decide_what_a_listing_shows(d):
    d.login("alice")
    d.login("bob")
    d.step(d.msg(M.list_query, "phone.alice", "persons"), d.msg(M.list_query, "phone.bob", "persons"),
           d.msg(M.list_query, "phone.bob", "secrets"))
    alice_rows = d.to("phone.alice", "listing")[0].get("items")
    bob_rows = d.to("phone.bob", "listing")[0].get("items")
    assert not any("bob@factory" in r for r in alice_rows) and any("bob@factory" in r for r in bob_rows)
    assert "unknown list 'secrets'" in d.to("phone.bob", "rejected")[0].get("reason")


def test_presence_times_out_and_returns_on_ping(d):
    d.login("alice")
    for _ in range(30):
        d.step()
    assert d.state.persons["alice"].presence == "available"      # 30 s without a ping is still in time
    d.step()
    assert d.state.persons["alice"].presence == "unavailable"
    d.step(d.msg(M.ping, "phone.alice"))
    assert d.state.persons["alice"].presence == "available"
    d.step(d.msg(M.logout, "phone.alice"))
    assert d.state.persons["alice"].presence == "offline"
    d.step(d.msg(M.ping, "phone.alice"))
    assert "not logged in" in d.to("phone.alice", "rejected")[0].get("reason")


# ---- requests -----------------------------------------------------------------------------------

def test_receipt_at_a_cell_frees_its_spot(d):
    d.login("alice")
    d.step(d.msg(M.claim, "troca_1", 2))
    d.step(d.msg(M.picked, "troca_1", 2, tag=201))
    d.step(d.msg(M.delivered, "troca_1", 2))
    assert d.state.packages[201].location == "a_out"
    d.step(d.msg(M.acknowledge, "phone.alice", 201))
    assert d.state.packages[201].location == "cell_a"
    # The spot is free again: a new package can be registered there.
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S2"))
    assert d.state.packages[300].location == "a_out"


def test_late_and_repeated_registrations_change_nothing(d):
    """A registration seen before the registry last placed the package is stale; one that
    repeats a live request is a duplicate: both get package_info, and nothing moves."""
    d.login("alice")
    seen = d.t
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S2", seen_at=seen))
    created = d.state.counter("created")
    request = d.state.packages[300].request_id
    # The same registration again (a second phone, a retry): the live request stands alone.
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S2", seen_at=seen))
    assert d.to("phone.alice", "package_info")[0].get("tag") == 300 and not d.to("phone.alice", "rejected")
    assert d.state.counter("created") == created and d.state.rejected_by_reason["duplicate"] == 1
    # Carried to the shelf, then the old sighting arrives once more: it must not move it back.
    d.step(d.msg(M.claim, "troca_1", request))
    d.step(d.msg(M.picked, "troca_1", request, tag=300))
    d.step(d.msg(M.delivered, "troca_1", request))
    assert d.state.packages[300].location == "shelf_1.L2S2"
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S2", seen_at=seen))
    info = d.to("phone.alice", "package_info")[0]
    assert info.get("tag") == 300 and not d.to("phone.alice", "rejected")
    assert d.state.packages[300].location == "shelf_1.L2S2" and d.state.counter("created") == created
    assert d.state.rejected_by_reason["stale"] == 1
    assert "seen at a_out" in d.state.journal[-1].detail and "placed it at shelf_1.L2S2" in d.state.journal[-1].detail
    # Seen there after that (the package came back): a registration as ever.
    d.step(d.msg(M.register_package, "phone.alice", 300, "bolts", "a_out", "shelf_1.L2S1", seen_at=d.t))
    assert d.state.packages[300].location == "a_out" and d.state.counter("created") == created + 1


def test_claim_conflict_grants_exactly_one(d):
    # Both robots claim request 1 in the same period; troca_2's claim was sent earlier.
    a = d.msg(M.claim, "troca_1", 1, sent_at=0.40)
    b = d.msg(M.claim, "troca_2", 1, sent_at=0.30)
    d.step(a, b)
    assert [m.recipient for m in d.out if m.kind == "claim_granted"] == ["troca_2"]
    assert d.to("troca_1", "claim_rejected")[0].get("reason") == "request 1 is claimed by troca_2"
    assert d.state.requests[1].status == CLAIMED and d.state.requests[1].robot == "troca_2"
    # Same send time: the robot name decides.  A repeat claim by the holder is granted again.
    c = d.msg(M.claim, "troca_2", 2, sent_at=5.0)
    e = d.msg(M.claim, "troca_1", 2, sent_at=5.0)
    d.step(c, e, d.msg(M.claim, "troca_2", 1))
    granted = [(m.recipient, m.get("request_id")) for m in d.out if m.kind == "claim_granted"]
    assert sorted(granted) == [("troca_1", 2), ("troca_2", 1)]
    assert d.state.counter("claims_granted") == 2


def test_lifecycle_notifies_the_destination_cell(d):
    d.login("alice")
    d.step(d.msg(M.claim, "troca_1", 2))
    d.step(d.msg(M.picked, "troca_1", 2, tag=201))
    assert "on its way to a_out" in d.to("phone.alice", "notification")[0].get("text")
    assert d.state.packages[201].location == "troca_1"
    d.step(d.msg(M.delivered, "troca_1", 2))
    assert "arrived at a_out" in d.to("phone.alice", "notification")[0].get("text")
    d.step(d.msg(M.acknowledge, "phone.alice", 201))
    r = d.state.requests[2]
    assert (r.status, r.acknowledged_by, r.picked_at - r.created_at, r.delivered_at - r.created_at) == \
        (DELIVERED, "alice", 3.0, 4.0)
    m = gm_metrics(d.state)
    assert m["requests.delivered"] == 1 and m["requests.attend_time_s.max"] == 3.0
    # Robots may not report for requests that are not theirs.
    d.step(d.msg(M.picked, "troca_2", 1))
    assert "is open, not claimed by troca_2" in d.to("troca_2", "rejected")[0].get("reason")
    # Acknowledged into cell_a, the package still stands on a_out until the cell takes it in:
    # a robot that sees it there reports no discrepancy, and the registry keeps it in the cell.
    assert d.state.packages[201].location == "cell_a"
    before = len(d.state.discrepancies)
    d.step(d.msg(M.inventory_report, "troca_1", (), (("a_out", 201),)))
    assert len(d.state.discrepancies) == before and d.state.packages[201].location == "cell_a"


def test_inventory_report_ignores_stale_sightings_and_packages_in_transit(d):
    # troca_1 picks package 201 (request 2) from shelf_1.L0S0 at t = 2.
    d.step(d.msg(M.claim, "troca_1", 2))
    d.step(d.msg(M.picked, "troca_1", 2, tag=201))
    assert d.state.packages[201].location == "troca_1" and d.state.packages[201].located_at == 2.0
    # troca_2 saw 201 on its shelf at t = 1.5, before the pick, and reports it later: nothing.
    d.step(d.msg(M.inventory_report, "troca_2", (), (("shelf_1.L0S0", 201, 1.5),)))
    # An untimed sighting dates from the message: sent at 1.0, still before the pick.
    d.step(d.msg(M.inventory_report, "troca_2", (), (("shelf_1.L0S0", 201),), sent_at=1.0))
    # Seen now where troca_1 is about to report it delivered: in transit, troca_1's to account for.
    d.step(d.msg(M.inventory_report, "troca_2", (), (("shelf_1.L2S0", 201, d.t),)))
    assert d.state.discrepancies == () and d.state.packages[201].location == "troca_1"
    # Delivered to its destination: a check of that location made before the delivery says nothing of it ...
    d.step(d.msg(M.delivered, "troca_1", 2))
    where, since = d.state.packages[201].location, d.state.packages[201].located_at
    d.step(d.msg(M.inventory_report, "troca_2", ((where, since - 0.5),), ()))
    assert d.state.discrepancies == ()
    # ... one made after it reports it missing, and a fresh sighting still corrects the registry.
    d.step(d.msg(M.inventory_report, "troca_2", ((where, d.t),), (("shelf_1.L2S2", 200, d.t),)))
    assert sorted((x.kind, x.tag) for x in d.state.discrepancies) == [("misplaced", 200), ("missing", 201)]
    assert d.state.packages[200].location == "shelf_1.L2S2"


def test_a_claimed_package_seen_beside_its_robot_is_being_picked_not_misplaced(d):
    # troca_1 stands at shelf_1 and has claimed request 2 (package 201 at shelf_1.L0S0); before it
    # reports the pick, troca_2 sees 201 lifted past the slot above: no discrepancy, no move.
    slot = d.state.locations["shelf_1.L0S0"]
    d.step(d.msg(M.status, "troca_1", slot.x + 0.9, slot.y, 0.0, 0.9, 0), d.msg(M.claim, "troca_1", 2))
    d.step(d.msg(M.inventory_report, "troca_2", (), (("shelf_1.L1S0", 201, d.t),)))
    assert d.state.discrepancies == () and d.state.packages[201].location == "shelf_1.L0S0"
    # The same sighting with troca_1 far away is a misplaced package.
    d.step(d.msg(M.status, "troca_1", slot.x + 0.9 + gmm.PICKING_RADIUS + 1.0, slot.y, 0.0, 0.9, 0))
    d.step(d.msg(M.inventory_report, "troca_2", (), (("shelf_1.L1S0", 201, d.t),)))
    assert [(x.kind, x.tag) for x in d.state.discrepancies] == [("misplaced", 201)]
    assert d.state.packages[201].location == "shelf_1.L1S0"


def test_silent_robot_reopens_its_request(d):
    d.step(d.msg(M.status, "troca_1", 1.0, 2.0, 0.0, 0.9, 0), d.msg(M.claim, "troca_1", 1))
    for _ in range(10):
        d.step()
    assert d.state.requests[1].status == CLAIMED
    d.step()
    r = d.state.requests[1]
    assert (r.status, r.robot, r.last_robot, r.failures) == (OPEN, "", "troca_1", 1) and "silent" in r.reason
    assert d.state.robots["troca_1"].silent
    assert any(rec[0] == 1 for rec in gmm.open_requests(d.state))
    # Another robot can take it now.
    d.step(d.msg(M.claim, "troca_2", 1))
    assert d.state.requests[1].robot == "troca_2"


def test_failures_reopen_then_ask_a_supervisor(d):
    d.login("bob")
    for k in range(3):
        d.step(d.msg(M.claim, "troca_1", 1))
        d.step(d.msg(M.failed, "troca_1", 1, f"grasp slipped {k}"))
        assert d.state.requests[1].status == OPEN
    assert d.state.requests[1].on_hold and gm_metrics(d.state)["requests.failed"] == 3
    ask = d.to("phone.bob", "advice_request")[0]
    assert ask.get("options") == ("retry", "cancel")
    d.step(d.msg(M.claim, "troca_2", 1))
    assert "on hold" in d.to("troca_2", "claim_rejected")[0].get("reason")
    d.step(d.msg(M.advice, "phone.bob", ask.get("advice_id"), "cancel"))
    assert d.state.requests[1].status == CANCELLED
    assert gm_metrics(d.state)["requests.cancelled"] == 1


def test_inventory_report_finds_three_kinds_of_discrepancy(d):
    # 201 is expected at shelf_1.L0S0: it is seen at L2S0 instead; 200 is missing from a_in; tag 999 is unknown.
    d.step(d.msg(M.inventory_report, "troca_1", ("shelf_1.L0S0", "a_in"), (("shelf_1.L2S0", 201),
                                                                        ("shelf_1.L0S1", 999))))
    kinds = sorted(x.kind for x in d.state.discrepancies)
    assert kinds == ["misplaced", "missing", "unknown_tag"]
    assert d.state.packages[201].location == "shelf_1.L2S0" and d.state.requests[2].pickup == "shelf_1.L2S0"
    assert d.state.packages[200].location == ""
    assert [r[0] for r in gmm.open_requests(d.state)] == [2]       # request 1 waits for its package
    # The same report again adds nothing; an unknown location rejects the whole report.
    d.step(d.msg(M.inventory_report, "troca_1", ("shelf_1.L2S0",), (("shelf_1.L2S0", 201), ("shelf_1.L0S1", 999))))
    assert len(d.state.discrepancies) == 3
    d.step(d.msg(M.inventory_report, "troca_1", ("attic",), ()))
    assert "unknown location 'attic'" in d.to("troca_1", "rejected")[0].get("reason")
    # The AR-tag relation answers robots and (logged-in) phones.
    d.step(d.msg(M.tag_query, "troca_1", 999), d.msg(M.tag_query, "troca_1", 10),
           d.msg(M.package_query, "troca_1", 201))
    infos = d.to("troca_1")
    assert (infos[0].get("known"), infos[0].get("location")) == (False, "shelf_1.L0S1")
    assert (infos[1].get("object_kind"), infos[1].get("name")) == ("shelf_slot", "shelf_1.L0S0")
    assert (infos[2].get("location"), infos[2].get("request_id")) == ("shelf_1.L2S0", 2)


def test_wrong_direction_and_address_are_rejected(d):
    d.step(Message(1, "troca_1", "gm", "claim_granted", (("request_id", 1), ("tag", 1), ("pickup", "a"),
                                                         ("destination", "b"))),
           Message(2, "troca_1", "troca_2", "claim", (("request_id", 1),)),
           Message(3, "stranger", "gm", "status", (("x", 0.0), ("y", 0.0), ("theta", 0.0), ("battery", 1.0),
                                                   ("task", 0))))
    reasons = dict(d.state.rejected_by_reason.items())
    assert reasons == {"wrong direction": 1, "not for gm": 1, "unknown robot": 1}
    assert not d.to("stranger")        # no answers to agents the GM does not know


def test_initial_packages_are_registered_at_t0(s0):
    assert sorted(s0.packages) == [200, 201]
    assert [(r.request_id, r.tag, r.status, r.created_at) for r in s0.requests.values()] == \
        [(1, 200, OPEN, 0.0), (2, 201, OPEN, 0.0)]
    assert s0.static_tags[30] == ("charger", "charger_1") and s0.static_tags[40] == ("robot", "troca_1")


def test_invariants_catch_a_lost_request(s0):
    lost = replace(s0, requests=gmm.FrozenMap({2: s0.requests[2]}))
    assert any("request ids" in p for p in check_invariants(lost))
    assert check_invariants(s0) == []


# ---- fuzzing ----------------------------------------------------------------------------------

NAMES = st.sampled_from(["gm", "troca_1", "troca_2", "phone.alice", "phone.bob", "stranger", "", "*", "x" * 100])
KEYS = st.sampled_from(["request_id", "tag", "x", "y", "theta", "battery", "task", "user", "password", "location",
                        "destination", "contents", "checked", "seen", "what", "advice_id", "choice", "reason",
                        "bogus"])
VALUES = st.one_of(st.integers(-5, 400), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                   st.sampled_from(["", "a_in", "a_out", "shelf_1.L0S0", "alice", "bob", "packages", "cancel",
                                    "x" * 5000]),
                   st.text(max_size=30), st.none(), st.lists(st.integers(), max_size=3),
                   st.tuples(st.sampled_from(["a_in", "shelf_1.L0S0", "nowhere"]), st.integers(0, 1000)).map(
                       lambda p: (p,)))


PLAUSIBLE = {
    "int": st.integers(0, 4), "int >= 0": st.sampled_from([0, 1, 2, 3, 200, 201, 300, 999, 10]),
    "float": st.floats(-10, 10), "float in [0, 1]": st.floats(0, 1), "bool": st.booleans(),
    "str": st.sampled_from(["", "gearbox", "blocked", "x" * 1024]),
    "name": st.sampled_from(["a_in", "a_out", "shelf_1.L0S0", "shelf_1.L2S2", "alice", "bob", "packages",
                             "requests", "cancel", "retry", "wait", "nowhere"]),
    "name or ''": st.sampled_from(["", "a_out", "shelf_1.L1S1", "nowhere"]),
    "tuple[name]": st.lists(st.sampled_from(["a_in", "shelf_1.L0S0", "shelf_1.L1S1"]), max_size=3).map(tuple),
    "tuple[str]": st.just(("x",)),
    "tuple[(location, tag[, time])]": st.lists(st.one_of(
        st.tuples(st.sampled_from(["a_in", "shelf_1.L0S0", "shelf_1.L2S0"]), st.sampled_from([200, 201, 999, 10])),
        st.tuples(st.sampled_from(["a_in", "shelf_1.L2S0"]), st.sampled_from([200, 201]), st.floats(-10, 10))),
        max_size=3).map(tuple),
    "tuple[name | (name, time)]": st.lists(st.one_of(
        st.sampled_from(["a_in", "shelf_1.L0S0", "shelf_1.L1S1"]),
        st.tuples(st.sampled_from(["a_in", "shelf_1.L0S0"]), st.floats(-10, 10))), max_size=3).map(tuple),
    "situation": st.sampled_from(M.HELP_SITUATIONS),
    "tuple[name], 2..4 distinct": st.lists(st.sampled_from(["retry", "skip", "wait", "cancel", "reroute"]),
                                           min_size=2, max_size=4, unique=True).map(tuple),
}


def _plausible(field_type):
    return PLAUSIBLE.get(field_type.name, st.just(((1, 200, "a_in", "a_out", 0.0),)))


# The kinds of the GM's protocol (messages.py's own): robot-to-robot kinds registered by other
# modules (the mind's traffic) would change the sample with the import order.
GM_KINDS = sorted(M.CONSTRUCTORS)


@st.composite
def fuzz_message(draw):
    """Half well-addressed messages with plausible fields (they reach the handlers), half anything."""
    choice = draw(st.integers(0, 9))
    if choice == 0:
        return draw(st.one_of(st.none(), st.integers(), st.text(max_size=10), st.just(("seq", "msg"))))
    if choice <= 5:
        kind = draw(st.sampled_from(GM_KINDS))
        fields = SCHEMAS[kind].fields
        body = tuple((f.name, draw(_plausible(f.type) if choice < 5 else st.just(_wrong(f.type))))
                     for f in fields if f.required or draw(st.booleans()))
        if kind == "login" and draw(st.booleans()):
            body = (("user", draw(st.sampled_from(["alice", "bob"]))),
                    ("password", operator_password(1, draw(st.sampled_from(["alice", "bob"])))))
        sender = draw(st.sampled_from(["troca_1", "troca_2", "phone.alice", "phone.bob", "stranger"]))
        return Message(draw(st.integers(0, 10 ** 6)), sender, "gm", kind, body, draw(st.floats(0, 100)))
    kind = draw(st.one_of(st.sampled_from(GM_KINDS), st.text(max_size=8)))
    body = tuple(draw(st.lists(st.tuples(KEYS, VALUES), max_size=5)))
    if draw(st.integers(0, 20)) == 0:
        body = draw(st.one_of(st.none(), st.text(max_size=5)))
    return Message(draw(st.one_of(st.integers(0, 10 ** 6), st.integers(), st.floats(), st.text(max_size=3))),
                   draw(NAMES), draw(st.sampled_from(["gm", "gm", "troca_1", "", 5])), kind, body,
                   draw(st.one_of(st.floats(0, 100), st.floats())))


@settings(max_examples=200, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.lists(st.lists(fuzz_message(), min_size=1, max_size=12), min_size=2, max_size=4))
def test_fuzz_gm_counts_every_message(config, s0, batches):
    state, t, seq, fed = s0, 0.0, 0, 0
    for batch in batches:
        t += 1.0
        entries = []
        for m in batch:
            seq += 1
            entries.append((seq, m))
        fed += len(entries)
        state, sent = gm_step(config, state, tuple(entries), t)
        bad = [(m, validate(m)) for m in sent if validate(m) is not None]
        assert not bad, bad[:2]
        state, _ = gm_step(config, state, tuple(entries), t + 0.5)   # a repeat of the same inbox changes nothing
    assert state.counter("accepted") + state.counter("rejected") == state.counter("handled") == fed
    assert check_invariants(state) == []


def test_fuzz_thousand_messages_in_one_run(config, s0):
    """Over 1000 random and malformed messages through one registry: every one counted, nothing raised."""
    strategy = fuzz_message()
    samples = []

    @settings(max_examples=1100, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
    @given(strategy)
    def collect(m):
        samples.append(m)
    collect()
    assert len(samples) >= 1000
    state, seq = s0, 0
    for start in range(0, len(samples), 25):
        batch = samples[start:start + 25]
        entries = tuple((seq + k + 1, m) for k, m in enumerate(batch))
        seq += len(batch)
        state, _ = gm_step(config, state, entries, 1.0 + start / 25)
    assert state.counter("accepted") + state.counter("rejected") == state.counter("handled") == len(samples)
    assert check_invariants(state) == []
    # The fuzz reaches the handlers, not only validate().
    assert state.counter("accepted") > 20 and len(state.rejected_by_reason) >= 5


# ---- the LeafSystem with the network, and its SQLite mirror ---------------------------------------

def _robot_script(name, until, claims):
    script = [(float(t), M.status(name, "gm", 0, 0.0, 6.0, 5.0 + t / 100, 0.0, 0.8, 0)) for t in range(0, until)]
    return script + [(t, ctor(name, "gm", 0, 0.0, *args)) for t, ctor, args in claims]


@pytest.fixture(scope="module")
def gm_run(scenario, tmp_path_factory):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from troca_drake.systems.network import Network, ScriptedAgent, network_agents
    out = tmp_path_factory.mktemp("gm_run")
    builder = DiagramBuilder()
    agents = network_agents(scenario)
    net = builder.AddSystem(Network(agents, 0.05, 0.0, scenario.seed, broadcast=list(ROBOTS)))
    gm = gmm.add_general_manager(builder, scenario, net, db_path=str(out / "gm.sqlite"))
    pw = operator_password(scenario.seed, "alice")
    scripts = {
        # Both robots claim request 1 at the same moment; troca_1 (earlier name) wins and delivers it.
        "troca_1": _robot_script("troca_1", 45, [(1.2, M.claim, (1,)), (3.2, M.picked, (1,)),
                                                 (6.2, M.delivered, (1,)), (8.2, M.inventory_report,
                                                  (("shelf_1.L0S0",), (("shelf_1.L0S0", 999),)))]),
        # troca_2 loses request 1, takes request 2 and falls silent at 4 s: request 2 is reopened.
        "troca_2": _robot_script("troca_2", 4, [(1.2, M.claim, (1,)), (2.2, M.claim, (2,))]),
        "phone.alice": [(0.5, M.login("phone.alice", "gm", 0, 0.0, "alice", pw))]
                       + [(float(t), M.ping("phone.alice", "gm", 0, 0.0)) for t in range(5, 11, 5)]
                       + [(7.5, M.acknowledge("phone.alice", "gm", 0, 0.0, 200))],
        "phone.bob": [(0.5, M.login("phone.bob", "gm", 0, 0.0, "bob", "not-his-password")),
                      (1.5, "a stray value on the port")],
    }
    agents_sys = {}
    for name, script in scripts.items():
        agent = builder.AddSystem(ScriptedAgent(name, script))
        builder.Connect(agent.GetOutputPort("outbox"), net.GetInputPort(f"{name}.outbox"))
        builder.Connect(net.GetOutputPort(f"{name}.inbox"), agent.GetInputPort("inbox"))
        agents_sys[name] = agent
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(45.0)
    ctx = sim.get_context()
    state = gm.registry(gm.GetMyContextFromRoot(ctx))
    gm.close(gm.GetMyContextFromRoot(ctx))
    received = {n: a.received(a.GetMyContextFromRoot(ctx)) for n, a in agents_sys.items()}
    return out, state, received, net.metrics(net.GetMyContextFromRoot(ctx))


def test_gm_in_a_diagram(gm_run):
    out, state, received, net_metrics = gm_run
    r1, r2 = state.requests[1], state.requests[2]
    assert (r1.status, r1.last_robot, r1.acknowledged_by) == (DELIVERED, "troca_1", "")   # alice works at cell_a
    assert r2.status == OPEN and r2.failures == 1 and "silent" in r2.reason
    assert [m.kind for m in received["troca_2"] if m.kind.startswith("claim")][:1] == ["claim_rejected"]
    assert state.persons["alice"].presence == "unavailable" and state.persons["bob"].failed_logins == 1
    assert any(m.kind == "login_failed" for m in received["phone.bob"])
    assert state.robots["troca_2"].silent and not state.robots["troca_1"].silent
    assert sorted(d.kind for d in state.discrepancies) == ["missing", "unknown_tag"]
    assert check_invariants(state) == []
    assert net_metrics["messages.malformed"] == 1 and net_metrics["messages.dropped"] == 0
    m = gm_metrics(state)
    assert m["requests.delivered"] == 1 and m["gm.logins"] == 1 and m["gm.failed_logins"] == 1


def test_gm_sqlite_matches_the_final_registry(gm_run):
    from troca_drake.gm_store import read_table, tag_relation
    out, state, _, _ = gm_run
    journal = read_table(out, "journal")
    assert [e["seq"] for e in journal] == list(range(1, state.next_event))       # no event missing
    assert journal[-1]["detail"] == state.journal[-1].detail
    requests = read_table(out, "requests")
    assert [(r["request_id"], r["status"], r["robot"], r["picked_at"], r["delivered_at"], r["failures"])
            for r in requests] == [(r.request_id, r.status, r.robot, r.picked_at, r.delivered_at, r.failures)
                                   for r in state.requests.values()]
    packages = read_table(out, "packages")
    assert [(p["tag"], p["location"], p["destination"]) for p in packages] == \
        [(p.tag, p.location, p.destination) for p in state.packages.values()]
    persons = read_table(out, "persons")
    assert [(p["user"], p["presence"], p["logins"], p["failed_logins"]) for p in persons] == \
        [(p.user, p.presence, p.logins, p.failed_logins) for p in state.persons.values()]
    assert all(len(p["password_hash"]) == 64 for p in persons)
    robots = read_table(out, "robots")
    assert [(r["name"], r["last_heard"], bool(r["silent"])) for r in robots] == \
        [(r.name, r.last_heard, r.silent) for r in state.robots.values()]
    tags = {t["tag"]: (t["object_kind"], t["name"], t["location"]) for t in read_table(out, "tags")}
    assert tags == tag_relation(state)
    assert len(read_table(out, "discrepancies")) == len(state.discrepancies)
    counters = {c["name"]: c["value"] for c in read_table(out, "counters")}
    assert counters == dict(state.counters.items())
    pw = operator_password(1, "alice")
    raw = (out / "gm.sqlite").read_bytes()
    assert pw.encode() not in raw and b"not-his-password" not in raw


def test_gm_system_ports(scenario):
    gm = gmm.GeneralManager(scenario)
    assert [gm.get_input_port(i).get_name() for i in range(gm.num_input_ports())] == ["inbox"]
    assert [gm.get_output_port(i).get_name() for i in range(gm.num_output_ports())] == ["outbox", "registry"]
    ctx = gm.CreateDefaultContext()
    gm.get_input_port(0).FixValue(ctx, gmm.Window())
    assert gm.GetOutputPort("outbox").Eval(ctx) == ()
    assert gm.metrics(ctx)["requests.created"] == 2


# ---- robots asking operators for help, operators writing to robots ------------------------------

HELP_OPERATORS = """
operators:
  - {user: aaron, role: operator, cell: ""}
  - {user: zoe, role: operator, cell: cell_a}
  - {user: yan, role: supervisor, cell: ""}
"""


@pytest.fixture
def hd(one_cell_text):
    """A Driver over one_cell with aaron (no cell), zoe (cell_a) and yan (supervisor)."""
    from troca_drake.scenario import load_scenario
    s = load_scenario(data=one_cell_text + HELP_OPERATORS)
    config = GMConfig(robots=ROBOTS, peers=ROBOTS + ("phone.aaron", "phone.zoe", "phone.yan"))
    driver = Driver(config, initial_state(s, config))
    driver.seed = s.seed
    return driver


def _help(d, request_id=2, situation="pick_failed", options=("retry", "skip"), sender="troca_1"):
    m = d.msg(M.help_request, sender, request_id, situation, "the grasp slipped twice; what now?", options)
    d.step(m)
    return m


def test_help_kinds_validate():
    good = M.help_request("troca_1", "gm", 1, 0.0, 0, "passage_blocked", "a pallet blocks aisle 2",
                          ("wait", "reroute", "give_up"))
    assert validate(good) is None
    for situation in M.HELP_SITUATIONS:
        assert validate(M.help_request("troca_1", "gm", 1, 0.0, 3, situation, "?", ("a", "b"))) is None
    for options, words in ((("retry",), "2 to 4 options"), (("a", "b", "c", "d", "e"), "2 to 4 options"),
                           (("a", "a"), "distinct"), (("a", ""), "must not be empty"), ("ab", "tuple")):
        bad = replace(good, body=tuple((k, options if k == "options" else v) for k, v in good.body))
        assert "options" in validate(bad) and words in validate(bad)
    bad = replace(good, body=tuple((k, "asleep" if k == "situation" else v) for k, v in good.body))
    assert "situation must be one of pick_failed, package_missing, passage_blocked" in validate(bad)
    answer = M.help_answer("gm", "troca_1", 1, 0.0, 0, "passage_blocked", "wait", "gm", 7)
    assert validate(answer) is None and answer.get("ref_msg_id") == 7
    assert "missing key 'answered_by'" in validate(replace(answer, body=answer.body[:3] + answer.body[4:]))
    # operator_message and operator_reply: one schema each, both directions.
    assert validate(M.operator_message("phone.alice", "gm", 1, 0.0, "troca_1", "status?")) is None
    forwarded = M.operator_message("gm", "troca_1", 1, 0.0, text="status?", user="alice", ref=4)
    assert validate(forwarded) is None and (forwarded.get("user"), forwarded.get("ref")) == ("alice", 4)
    assert "ref must be >= 0" in validate(replace(forwarded, body=forwarded.body[:2] + (("ref", -1),)))
    assert validate(M.operator_reply("troca_1", "gm", 1, 0.0, 4, "idle at the charger")) is None
    assert validate(M.operator_reply("gm", "phone.alice", 1, 0.0, 4, "idle", robot="troca_1")) is None
    assert "missing key 'ref'" in validate(Message(1, "troca_1", "gm", "operator_reply", (("text", "x"),)))
    asked = M.advice_request("gm", "phone.alice", 1, 0.0, 1, 0, "?", ("a", "b"), robot="troca_1")
    assert validate(asked) is None and asked.get("robot") == "troca_1"
    assert validate(M.advice_request("gm", "phone.alice", 1, 0.0, 1, 0, "?", ("a", "b"))) is None


def test_help_request_asks_the_cell_operator_and_answers_the_robot(hd):
    hd.login("aaron")
    hd.login("yan")
    hd.login("zoe")
    # Request 2 goes shelf_1.L0S0 -> a_out: zoe works at cell_a, which owns a_out.
    m = _help(hd, 2)
    assert hd.to("troca_1", "accepted")[0].get("ref_msg_id") == m.msg_id
    ask = hd.to("phone.zoe", "advice_request")
    assert len(ask) == 1 and not hd.to("phone.aaron") and not hd.to("phone.yan")
    ask = ask[0]
    assert (ask.get("robot"), ask.get("request_id"), ask.get("options")) == ("troca_1", 2, ("retry", "skip"))
    assert ask.get("question").startswith("troca_1 asks (pick_failed, request 2): the grasp slipped")
    assert [e.kind for e in hd.state.journal][-2:] == ["help_requested", "advice_asked"]
    # No request: anyone logged in, by user name.
    _help(hd, 0, "passage_blocked", ("wait", "reroute"), sender="troca_2")
    other = hd.to("phone.aaron", "advice_request")[0]
    assert other.get("robot") == "troca_2" and other.get("request_id") == 0
    # Picking the request does not close the robot's question.
    hd.step(hd.msg(M.claim, "troca_1", 2))
    hd.step(hd.msg(M.picked, "troca_1", 2))
    assert not hd.state.advice[ask.get("advice_id")].choice
    # Only the person asked (or a supervisor) answers, with one of the options.
    hd.step(hd.msg(M.advice, "phone.aaron", ask.get("advice_id"), "skip"))
    assert "was not asked" in hd.to("phone.aaron", "rejected")[0].get("reason")
    hd.step(hd.msg(M.advice, "phone.zoe", ask.get("advice_id"), "cancel"))
    assert "not one of retry, skip" in hd.to("phone.zoe", "rejected")[0].get("reason")
    hd.step(hd.msg(M.advice, "phone.zoe", ask.get("advice_id"), "skip"))
    answer = hd.to("troca_1", "help_answer")
    assert len(answer) == 1 and validate(answer[0]) is None
    assert answer[0].as_dict() == {"request_id": 2, "situation": "pick_failed", "choice": "skip",
                                   "answered_by": "zoe", "ref_msg_id": m.msg_id}
    assert hd.to("phone.zoe", "accepted")[0].get("about") == "advice"
    assert hd.state.requests[2].status == "picked"          # the GM leaves the choice to the robot
    assert any(e.kind == "help_answered" and e.actor == "zoe" for e in hd.state.journal)
    # The supervisor may answer the other one.
    hd.step(hd.msg(M.advice, "phone.yan", other.get("advice_id"), "reroute"))
    assert hd.to("troca_2", "help_answer")[0].get("answered_by") == "yan"
    metrics = gm_metrics(hd.state)
    assert (metrics["help.requested"], metrics["help.answered"], metrics["help.timed_out"],
            metrics["help.pending"]) == (2, 2, 0, 0)
    assert metrics["help.answer_time_s.max"] == 6.0 and metrics["help.answer_time_s.mean"] == 6.0


def test_help_request_times_out_with_the_first_option(hd):
    hd.login("zoe")
    m = _help(hd, 1, "package_missing", ("wait", "cancel"))      # a_in (cell_a) -> shelf_1.L1S1
    ask = hd.to("phone.zoe", "advice_request")[0]
    asked_at = hd.t
    while hd.t < asked_at + 119.0:
        hd.step(hd.msg(M.ping, "phone.zoe"))
        assert not hd.to("troca_1", "help_answer")
    hd.step(hd.msg(M.ping, "phone.zoe"))
    assert hd.t == asked_at + 120.0
    answer = hd.to("troca_1", "help_answer")[0]
    assert (answer.get("choice"), answer.get("answered_by"), answer.get("ref_msg_id")) == ("wait", "gm", m.msg_id)
    assert hd.state.journal[-1].kind == "help_timed_out"
    hd.step(hd.msg(M.advice, "phone.zoe", ask.get("advice_id"), "cancel"))
    assert "was answered by gm" in hd.to("phone.zoe", "rejected")[0].get("reason")
    assert not hd.to("troca_1")
    metrics = gm_metrics(hd.state)
    assert (metrics["help.requested"], metrics["help.answered"], metrics["help.timed_out"]) == (1, 0, 1)
    assert metrics["help.answer_time_s.mean"] is None


def test_help_timeout_is_a_config_setting(hd):
    hd.config = replace(hd.config, help_timeout=5.0)
    _help(hd, 0, "passage_blocked", ("wait", "reroute"))
    for _ in range(4):
        hd.step()
    assert not hd.to("troca_1", "help_answer")
    hd.step()
    assert hd.to("troca_1", "help_answer")[0].get("choice") == "wait"
    assert GMConfig().help_timeout == 120.0


def test_help_waits_for_someone_to_log_in(hd):
    _help(hd, 2)
    assert hd.to("troca_1", "accepted") and not [m for m in hd.out if m.kind == "advice_request"]
    hd.step()
    hd.login("aaron")
    ask = hd.to("phone.aaron", "advice_request")
    assert len(ask) == 1 and ask[0].get("robot") == "troca_1"
    assert gm_metrics(hd.state)["help.pending"] == 1
    hd.step(hd.msg(M.advice, "phone.aaron", ask[0].get("advice_id"), "retry"))
    assert hd.to("troca_1", "help_answer")[0].get("answered_by") == "aaron"


def test_help_request_rejections_and_repeats(hd):
    hd.login("zoe")
    _help(hd, 99)
    assert "unknown request 99" in hd.to("troca_1", "rejected")[0].get("reason")
    hd.step(hd.msg(M.help_request, "phone.zoe", 0, "pick_failed", "?", ("a", "b")))
    assert "not a registered robot" in hd.to("phone.zoe", "rejected")[0].get("reason")
    hd.step(Message(9, "troca_1", "gm", "help_request", (("request_id", 0), ("situation", "pick_failed"),
                                                         ("question", "?"), ("options", ("only",)))))
    rejected = hd.to("troca_1", "rejected")[0]
    assert rejected.get("ref_msg_id") == 9 and "malformed" in rejected.get("reason")
    assert "2 to 4 options" in rejected.get("reason")
    first = _help(hd, 2)
    again = _help(hd, 2)                       # a repeat while pending asks nothing new
    assert hd.to("troca_1", "accepted")[0].get("ref_msg_id") == again.msg_id
    assert not [m for m in hd.out if m.kind == "advice_request"]
    assert gm_metrics(hd.state)["help.requested"] == 1
    ask = [a for a in hd.state.advice.values() if a.advice_id in hd.state.help][0]
    hd.step(hd.msg(M.advice, "phone.zoe", ask.advice_id, "retry"))
    assert hd.to("troca_1", "help_answer")[0].get("ref_msg_id") == first.msg_id
    assert dict(hd.state.rejected_by_reason.items()) == {"unknown request": 1, "unknown robot": 1, "malformed": 1}


def test_help_does_not_block_the_gms_own_advice(d):
    d.login("bob")
    d.step(d.msg(M.help_request, "troca_1", 1, "pick_failed", "?", ("retry", "skip")))
    for k in range(3):
        d.step(d.msg(M.claim, "troca_1", 1))
        d.step(d.msg(M.failed, "troca_1", 1, f"grasp slipped {k}"))
    asks = [m for m in d.out if m.kind == "advice_request"]
    assert asks and asks[0].get("options") == ("retry", "cancel") and asks[0].get("robot") is None


def test_operator_message_reaches_the_robot_and_the_reply_the_phone(d):
    d.login("alice")
    ask = d.msg(M.operator_message, "phone.alice", "troca_1", "where is package 200?")
    d.step(ask)
    fwd = d.to("troca_1", "operator_message")
    assert len(fwd) == 1 and validate(fwd[0]) is None
    assert fwd[0].as_dict() == {"text": "where is package 200?", "user": "alice", "ref": 1}
    assert d.to("phone.alice", "accepted")[0].get("ref_msg_id") == ask.msg_id
    d.step(d.msg(M.operator_message, "phone.alice", "troca_2", "status?"))
    assert d.to("troca_2", "operator_message")[0].get("ref") == 2
    reply = d.msg(M.operator_reply, "troca_1", 1, "package 200 is at a_in")
    d.step(reply)
    back = d.to("phone.alice", "operator_reply")
    assert len(back) == 1 and validate(back[0]) is None
    assert back[0].as_dict() == {"ref": 1, "text": "package 200 is at a_in", "robot": "troca_1"}
    assert d.to("troca_1", "accepted")[0].get("ref_msg_id") == reply.msg_id
    kinds = [e.kind for e in d.state.journal]
    assert kinds.count("operator_message") == 2 and kinds.count("operator_reply") == 1
    metrics = gm_metrics(d.state)
    assert (metrics["operator_messages.sent"], metrics["operator_messages.answered"]) == (2, 1)


def test_operator_message_rejections(d):
    d.step(d.msg(M.operator_message, "phone.alice", "troca_1", "status?"))
    assert "not logged in" in d.to("phone.alice", "rejected")[0].get("reason")
    d.login("alice")
    for body, words in (((("robot", "troca_9"), ("text", "hi")), "unknown robot 'troca_9'"),
                        ((("text", "hi"),), "needs 'robot'"),
                        ((("robot", "troca_1"), ("text", "hi"), ("ref", 3)), "only 'robot' and 'text'")):
        d.step(Message(50 + len(body), "phone.alice", "gm", "operator_message", body, d.t))
        assert words in d.to("phone.alice", "rejected")[0].get("reason")
        assert not d.to("troca_1") and not d.to("troca_9")
    d.step(d.msg(M.operator_message, "troca_1", "troca_2", "hello"))
    assert "a robot answers with operator_reply" in d.to("troca_1", "rejected")[0].get("reason")
    assert d.state.rejected_by_reason["wrong direction"] == 1
    d.step(d.msg(M.operator_reply, "troca_1", 1, "nobody asked"))
    assert "no operator_message with ref 1" in d.to("troca_1", "rejected")[0].get("reason")
    d.step(d.msg(M.operator_message, "phone.alice", "troca_1", "status?"))
    d.step(d.msg(M.operator_reply, "troca_2", 1, "me?"))
    assert "was sent to troca_1, not troca_2" in d.to("troca_2", "rejected")[0].get("reason")
    d.step(d.msg(M.operator_reply, "phone.alice", 1, "me!"))
    assert "not a registered robot" in d.to("phone.alice", "rejected")[0].get("reason")
    d.step(d.msg(M.logout, "phone.alice"))
    d.step(d.msg(M.operator_reply, "troca_1", 1, "idle"))
    assert "alice is logged out" in d.to("troca_1", "rejected")[0].get("reason")
    assert not d.to("phone.alice")
    assert gm_metrics(d.state)["operator_messages.answered"] == 0
    reasons = dict(d.state.rejected_by_reason.items())
    assert reasons["logged out"] == 1 and reasons["unknown ref"] == 1 and reasons["not yours"] == 1


def _conversation(d):
    d.login("alice")
    d.login("bob")
    d.step(d.msg(M.help_request, "troca_1", 2, "pick_failed", "?", ("retry", "skip")),
           d.msg(M.help_request, "troca_2", 0, "passage_blocked", "?", ("wait", "reroute")),
           d.msg(M.operator_message, "phone.bob", "troca_2", "status?"))
    d.step(d.msg(M.operator_reply, "troca_2", 1, "waiting"), d.msg(M.advice, "phone.alice", 1, "skip"))
    for _ in range(125):
        d.step(d.msg(M.ping, "phone.alice"))
    return d.state


def test_help_and_operator_messages_are_deterministic(config, s0, scenario):
    runs = []
    for _ in range(2):
        driver = Driver(config, s0)
        driver.seed = scenario.seed
        runs.append(_conversation(driver))
    assert runs[0] == runs[1]
    assert gm_metrics(runs[0]) == gm_metrics(runs[1])
    m = gm_metrics(runs[0])
    assert (m["help.requested"], m["help.answered"], m["help.timed_out"], m["operator_messages.answered"]) == \
        (2, 1, 1, 1)
