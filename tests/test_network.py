"""The Network: latency, seeded loss, ordering, malformed input, broadcast, determinism; and a small diagram."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from troca_drake import messages as M
from troca_drake.messages import Message, Window
from troca_drake.noise import TABLE_SIZE
from troca_drake.systems.network import (NetConfig, NetState, Network, ScriptedAgent, network_metrics,
                                         network_step)

AGENTS = ("gm", "troca_1", "troca_2", "phone.alice")


def config(latency=0.1, loss=0.0, seed=3):
    from troca_drake.noise import rng_for
    return NetConfig(AGENTS, latency, loss, ("troca_1", "troca_2"), 8, rng_for(seed, "network").random(TABLE_SIZE))


class Bus:
    """Drives network_step at a fixed period with per-agent outbox windows."""

    def __init__(self, cfg, period=0.05):
        self.cfg, self.period = cfg, period
        self.state = NetState.initial(len(cfg.agents))
        self.inboxes = tuple(Window() for _ in cfg.agents)
        self.outboxes = {a: Window() for a in cfg.agents}
        self.ids = {a: 0 for a in cfg.agents}
        self.k = 0
        self.log: list[tuple[float, str, Message]] = []

    @property
    def t(self):
        return self.k * self.period

    def send(self, sender, recipient, kind="ping", **fields):
        self.ids[sender] += 1
        m = M.make(kind, sender, recipient, self.ids[sender], self.t, **fields)
        self.outboxes[sender] = M.append_window(self.outboxes[sender], [m], 4)
        return m

    def put(self, agent, value):
        self.outboxes[agent] = value

    def tick(self, n=1):
        for _ in range(n):
            before = [len(b) and b[-1][0] for b in self.inboxes]
            self.state, self.inboxes = network_step(self.cfg, self.state, self.inboxes,
                                                    [self.outboxes[a] for a in self.cfg.agents], self.t)
            for i, a in enumerate(self.cfg.agents):
                for seq, m in self.inboxes[i]:
                    if seq > (before[i] or 0):
                        self.log.append((self.t, a, m))
            self.k += 1


def test_latency_and_window():
    bus = Bus(config(latency=0.1))
    bus.send("troca_1", "gm")
    bus.tick(2)                      # taken at t=0, due at t=0.1
    assert bus.log == []
    bus.tick()
    assert [(round(t, 3), a, m.sender) for t, a, m in bus.log] == [(0.1, "gm", "troca_1")]
    bus.tick(5)                      # the message stays in the window but is taken only once
    assert bus.state.sent == 1 and bus.state.delivered == 1
    seqs = [seq for seq, _ in bus.inboxes[0]]
    assert seqs == [1]


def test_order_is_arrival_then_sender_then_msg_id():
    bus = Bus(config(latency=0.0))
    bus.send("troca_2", "gm")
    bus.send("troca_2", "gm")
    bus.send("troca_1", "gm")
    bus.send("phone.alice", "gm")
    bus.tick()
    assert [(m.sender, m.msg_id) for _, _, m in bus.log] == [("phone.alice", 1), ("troca_1", 1), ("troca_2", 1),
                                                             ("troca_2", 2)]
    assert [seq for seq, _ in bus.inboxes[0]] == [1, 2, 3, 4]


def test_inbox_is_bounded_and_seq_keeps_counting():
    bus = Bus(config(latency=0.0))
    for _ in range(5):
        for _ in range(4):
            bus.send("troca_1", "gm")
        bus.tick()
    assert [seq for seq, _ in bus.inboxes[0]] == list(range(13, 21))   # capacity 8, the most recent
    assert bus.state.overrun == 0


def test_overrun_is_counted_when_a_window_is_too_short():
    bus = Bus(config(latency=0.0))
    for _ in range(6):                      # six messages into a window of four before the network looks
        bus.send("troca_1", "gm")
    bus.tick()
    assert bus.state.sent == 4 and bus.state.overrun == 0   # the first look cannot know what it missed
    for _ in range(6):
        bus.send("troca_1", "gm")
    bus.tick()
    assert bus.state.overrun == 2


def test_broadcast_reaches_every_robot_but_the_sender():
    bus = Bus(config(latency=0.0))
    bus.send("gm", "*", "requests_query")
    bus.send("troca_1", "*", "requests_query")
    bus.tick()
    assert sorted((a, m.sender) for _, a, m in bus.log) == [("troca_1", "gm"), ("troca_2", "gm"),
                                                             ("troca_2", "troca_1")]
    assert bus.state.sent == 2 and bus.state.delivered == 3


def test_malformed_are_dropped_counted_and_logged_once():
    bus = Bus(config(latency=0.0))
    good = bus.send("troca_1", "gm")
    bad_kind = replace(good, msg_id=2, kind="teleport")
    spoof = replace(good, msg_id=3, sender="troca_2")
    nowhere = replace(good, msg_id=4, recipient="mars")
    nan_time = replace(good, msg_id=5, sent_at=math.nan)
    bus.put("troca_1", (good, bad_kind, spoof, nowhere, nan_time, "junk", replace(good, msg_id="7")))
    bus.put("troca_2", ["not", "a", "tuple"])
    for _ in range(3):
        bus.tick()
    s = bus.state
    assert (s.sent, s.delivered, s.malformed) == (1, 1, 7)
    assert dict(s.reasons) == {"invalid message": 2, "sender mismatch": 1, "unknown recipient": 1,
                               "wrong type on port": 3}
    reasons = [r.reason for r in s.rejections]
    assert any("unknown kind 'teleport'" in r for r in reasons)
    assert any("names sender 'troca_2'" in r for r in reasons)
    assert any("unknown recipient 'mars'" in r for r in reasons)
    assert any("sent_at must be finite" in r for r in reasons)
    assert any("outbox of 'troca_2' is a list" in r for r in reasons)
    # New junk is counted again; junk that stays is not.
    bus.put("troca_2", ("other junk",))
    bus.tick(3)
    assert bus.state.malformed == 8
    m = network_metrics(bus.state)
    assert m["messages.malformed"] == 8 and m["messages.malformed_by_reason.wrong_type_on_port"] == 4


def test_loss_is_seeded_and_deterministic():
    def run(seed, loss):
        bus = Bus(config(latency=0.05, loss=loss, seed=seed))
        for _ in range(200):
            bus.send("troca_1", "gm")
            bus.tick()
        bus.tick(2)
        return bus.state, [m.msg_id for _, _, m in bus.log]

    a_state, a = run(3, 0.3)
    b_state, b = run(3, 0.3)
    assert a == b and a_state == b_state
    _, c = run(4, 0.3)
    assert c != a
    assert a_state.sent == 200 and a_state.delivered + a_state.dropped == 200
    assert 30 < a_state.dropped < 90           # about 30 % of 200
    none_state, none = run(3, 0.0)
    assert none_state.dropped == 0 and none == list(range(1, 201))


@st.composite
def outbox_item(draw, i):
    """Either a message with a fresh msg_id i (random content) or unidentifiable junk."""
    if draw(st.integers(0, 5)) == 0:
        return draw(st.one_of(st.none(), st.integers(), st.text(max_size=20), st.floats(),
                              st.builds(Message, st.text(max_size=3), st.text(max_size=3), st.text(max_size=3),
                                        st.text(max_size=3))))
    kind = draw(st.one_of(st.sampled_from(sorted(M.SCHEMAS)), st.text(max_size=6)))
    body = draw(st.one_of(st.just(()), st.lists(st.tuples(st.sampled_from(["tag", "request_id", "x", "zz"]),
                                                          st.one_of(st.integers(-3, 3), st.floats(),
                                                                    st.text(max_size=3000))),
                                                max_size=4).map(tuple)))
    sender = draw(st.sampled_from(["troca_1", "troca_1", "troca_1", "troca_2", "", "x" * 80]))
    recipient = draw(st.sampled_from(["gm", "troca_2", "*", "mars", ""]))
    return Message(i, sender, recipient, kind, body, draw(st.floats()))


def _expected_count(items) -> int:
    """Items the network must count: every identifiable one, and junk unless identical junk just left the port."""
    count, previous = 0, None
    for item in items:
        junk = not (isinstance(item, Message) and type(item.msg_id) is int and item.msg_id >= 0)
        fp = M.fingerprint(item) if junk else None
        if not junk or fp != previous:
            count += 1
        previous = fp
    return count


FAST = dict(deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate],
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@settings(max_examples=25, derandomize=True, database=None, **FAST)
@given(st.data())
def test_fuzz_network_counts_every_item(data):
    """Random and malformed outbox items, one new per tick: each is sent or counted malformed, nothing raises."""
    bus = Bus(config(latency=0.05, loss=0.2))
    n = data.draw(st.integers(40, 60))
    items = []
    for i in range(1, n + 1):
        item = data.draw(outbox_item(i))
        items.append(item)
        bus.put("troca_1", (item,))
        bus.tick()
    bus.tick(3)
    s = bus.state
    assert s.sent + s.malformed == _expected_count(items)
    assert s.delivered + s.dropped >= s.sent - 1 - sum(1 for f in s.in_flight)   # broadcast copies add more
    assert all(M.validate(m) is None for box in bus.inboxes for _, m in box)


def test_fuzz_thousand_items():
    items = []

    @settings(max_examples=1100, database=None, derandomize=True, **FAST)
    @given(st.integers(1, 10 ** 6).flatmap(lambda i: outbox_item(i)))
    def collect(item):
        items.append(item)
    collect()
    assert len(items) >= 1000
    bus = Bus(config(latency=0.0, loss=0.1))
    fed = []
    for i, item in enumerate(items, start=1):
        if isinstance(item, Message) and type(item.msg_id) is int:
            item = replace(item, msg_id=i)
        fed.append(item)
        bus.put("troca_1", (item, "tail junk"))       # a junk item that stays on the port is counted once
        bus.tick()
    assert bus.state.sent + bus.state.malformed == _expected_count(fed) + 1
    assert sum(1 for item in fed if isinstance(item, Message)) > 800


# ---- the LeafSystem in a diagram ------------------------------------------------------------

def _diagram(latency, loss, seed, script_a, script_b):
    builder = DiagramBuilder()
    net = builder.AddSystem(Network(["a", "b"], latency, loss, seed, broadcast=["a", "b"]))
    a = builder.AddSystem(ScriptedAgent("a", script_a))
    b = builder.AddSystem(ScriptedAgent("b", script_b, react=lambda m, t: (
        [M.make("accepted", "b", m.sender, 0, t, ref_msg_id=m.msg_id, about=m.kind)] if m.kind == "ping" else [])))
    for agent in (a, b):
        builder.Connect(agent.GetOutputPort("outbox"), net.GetInputPort(f"{agent.agent}.outbox"))
        builder.Connect(net.GetOutputPort(f"{agent.agent}.inbox"), agent.GetInputPort("inbox"))
    diagram = builder.Build()
    return diagram, net, a, b


def test_network_in_a_diagram_round_trip_and_determinism():
    script = [(0.1 * k, M.ping("a", "b", 0, 0.0)) for k in range(1, 21)] + [(2.5, "junk on the port")]

    def run():
        diagram, net, a, b = _diagram(0.1, 0.25, 9, script, [])
        sim = Simulator(diagram)
        sim.AdvanceTo(4.0)
        ctx = sim.get_context()
        return (net.metrics(net.GetMyContextFromRoot(ctx)), a.received(a.GetMyContextFromRoot(ctx)),
                b.received(b.GetMyContextFromRoot(ctx)))

    m1, a1, b1 = run()
    m2, a2, b2 = run()
    assert (m1, a1, b1) == (m2, a2, b2)
    assert m1["messages.malformed"] == 1
    pings = [m for m in b1 if m.kind == "ping"]
    assert 5 <= len(pings) < 20 and m1["messages.dropped"] > 0
    # Each ping took at least the latency plus the periods of sender, network and receiver.
    answers = {m.get("ref_msg_id") for m in a1 if m.kind == "accepted"}
    assert answers <= {p.msg_id for p in pings} and answers
    assert m1["messages.sent"] == 20 + len(pings)


def test_network_rejects_bad_parameters():
    with pytest.raises(ValueError):
        Network(["a", "a"], 0.1, 0.0, 1)
    with pytest.raises(ValueError):
        Network(["a"], 0.1, 1.0, 1)
    with pytest.raises(ValueError):
        Network(["a"], 0.1, 0.0, 1, broadcast=["z"])


def test_add_network_from_scenario(one_cell):
    from troca_drake.systems.network import add_network, network_agents
    builder = DiagramBuilder()
    agents = network_agents(one_cell)
    net = add_network(builder, agents, one_cell)
    assert net.agents == ("gm", "troca_1") and net.config.broadcast == ("troca_1",)
    assert net.config.latency_s == one_cell.network.latency_s
    assert net.GetOutputPort("troca_1.inbox") and net.GetInputPort("gm.outbox")
