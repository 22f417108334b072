"""The network: a deterministic, socket-like message bus between agents.

Paper section 3 and Fig. 19: the robots reach the General Manager and each
other through network sockets, and operators reach the GM from their phones.
Here one `Network` LeafSystem carries every `Message` (troca_drake/messages.py)
with a latency, a seeded loss and a fixed order.

Ports, for each agent ``a`` in `agents`:
  input   ``a.outbox``  abstract: tuple of Message, the sender's most recent
          messages with increasing msg_id (a bounded window).  The network
          remembers the last msg_id it took from each sender, so it sees every
          message as long as the window holds at least what the sender sends
          in one network period.
  output  ``a.inbox``   abstract: tuple of (delivery_seq, Message), the most
          recent deliveries to ``a`` (at most `inbox_capacity`), from state.
          delivery_seq counts 1, 2, ... per recipient; a consumer handles the
          entries above the last seq it handled.
  output  ``stats``     abstract: the NetState (counters and recent rejections).

Every `period` the network takes the new messages of every outbox (agents in
order), drops malformed ones (validate fails, sender differs from the outbox's
agent, unknown recipient, duplicate msg_id, or anything that is not a Message
with a valid msg_id), draws the loss of each copy from a seeded uniform table
(noise.rng_for(seed, name), read by a counter in state), and schedules the rest
to arrive `latency_s` later.  Arrived messages are delivered in order of
(arrival time, sender, msg_id, recipient).  Recipient ``*`` is a broadcast to
every robot (the `broadcast` agents) except the sender; each copy is a
delivery and may be lost on its own.

Metrics (`network_metrics`): messages.sent (valid messages taken),
messages.delivered (copies delivered), messages.dropped (copies lost),
messages.malformed (rejections), plus messages.overrun (msg_ids a sender
skipped: its window was too short for the network to see them).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from troca_drake.interfaces import abstract_value, replace
from troca_drake.leaf import NOTHING, LeafSystem, eval_or
from troca_drake.messages import (BROADCAST, GM, MAX_ID, Message, Window, append_window, fingerprint,
                                  validate)
from troca_drake.noise import TABLE_SIZE, rng_for

# Recent rejections kept in state (the counts are kept in full).
RECENT_REJECTIONS = 32
# Deliveries due within this of the current tick are delivered now.
TIME_EPS = 1e-9

# Reason categories counted in NetState.reasons.
WRONG_TYPE = "wrong type on port"
INVALID = "invalid message"
SPOOFED = "sender mismatch"
UNKNOWN_RECIPIENT = "unknown recipient"
DUPLICATE = "duplicate msg_id"
LOST = "lost"


@dataclass(frozen=True)
class Rejection:
    time: float
    agent: str          # the outbox it came from
    msg_id: int         # -1 where the value had no valid msg_id
    reason: str


@dataclass(frozen=True)
class InFlight:
    arrival: float
    sender: str
    msg_id: int
    recipient: int      # index into agents
    message: Message


@dataclass(frozen=True)
class NetState:
    """Everything the network remembers; immutable, shared on deepcopy."""

    last_taken: tuple[int, ...]             # per agent: the last msg_id taken (-1: none)
    junk: tuple[tuple[str, ...], ...]       # per agent: fingerprints of the junk last seen
    next_seq: tuple[int, ...]               # per agent: the next delivery_seq
    in_flight: tuple[InFlight, ...] = ()
    loss_counter: int = 0
    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    malformed: int = 0
    overrun: int = 0
    reasons: tuple[tuple[str, int], ...] = ()   # (category, count), sorted
    rejections: tuple[Rejection, ...] = ()      # the most recent RECENT_REJECTIONS

    def __deepcopy__(self, memo):
        return self

    @staticmethod
    def initial(n_agents: int) -> "NetState":
        return NetState(last_taken=(-1,) * n_agents, junk=((),) * n_agents, next_seq=(1,) * n_agents)


@dataclass(frozen=True)
class NetConfig:
    agents: tuple[str, ...]
    latency_s: float
    loss: float
    broadcast: tuple[str, ...]
    inbox_capacity: int
    uniforms: Any = field(compare=False, repr=False)   # the seeded table of U(0, 1) draws

    def index(self, name: str) -> int:
        return self.agents.index(name)


def _valid_id(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 0 <= value <= MAX_ID


def network_step(cfg: NetConfig, state: NetState, inboxes: Sequence[tuple], outboxes: Sequence[Any],
                 t: float) -> tuple[NetState, tuple[Window, ...]]:
    """One network period: take, check, lose, schedule, deliver.  Pure: returns new values."""
    n = len(cfg.agents)
    names = set(cfg.agents)
    last_taken = list(state.last_taken)
    junk = list(state.junk)
    reasons = Counter(dict(state.reasons))
    rejections: list[Rejection] = []
    sent, dropped, overrun = state.sent, state.dropped, state.overrun
    counter = state.loss_counter
    flights = list(state.in_flight)

    def reject(agent: str, msg_id: int, category: str, reason: str) -> None:
        reasons[category] += 1
        rejections.append(Rejection(t, agent, msg_id, reason))

    for i, agent in enumerate(cfg.agents):
        value = outboxes[i] if i < len(outboxes) else None
        if value is None:
            junk[i] = ()
            continue
        candidates: list[Message] = []
        junk_now: list[tuple[str, str]] = []
        if not isinstance(value, tuple):
            junk_now.append((fingerprint(value),
                             f"outbox of '{agent}' is a {type(value).__name__}, not a tuple of Message"))
        else:
            for k, item in enumerate(value):
                if isinstance(item, Message) and _valid_id(item.msg_id):
                    candidates.append(item)
                elif isinstance(item, Message):
                    junk_now.append((fingerprint(item), f"outbox of '{agent}'[{k}]: msg_id must be an integer "
                                                        f"in [0, 2^63), got {type(item.msg_id).__name__}"))
                else:
                    junk_now.append((fingerprint(item), f"outbox of '{agent}'[{k}] is a {type(item).__name__}, "
                                                        "not a Message"))
        # Junk has no msg_id: count each piece once, while it stays on the port.
        before = Counter(junk[i])
        for fp, reason in junk_now:
            if before[fp] > 0:
                before[fp] -= 1
            else:
                reject(agent, -1, WRONG_TYPE, reason)
        junk[i] = tuple(sorted(fp for fp, _ in junk_now))
        new = sorted((m for m in candidates if int(m.msg_id) > last_taken[i]), key=lambda m: int(m.msg_id))
        if not new:
            continue
        if int(new[0].msg_id) > last_taken[i] + 1 and last_taken[i] >= 0:
            overrun += int(new[0].msg_id) - last_taken[i] - 1
        previous_id = None
        for m in new:
            msg_id = int(m.msg_id)
            if msg_id == previous_id:
                reject(agent, msg_id, DUPLICATE, f"'{agent}' sent msg_id {msg_id} twice in its outbox")
                continue
            previous_id = msg_id
            problem = validate(m)
            if problem is not None:
                reject(agent, msg_id, INVALID, f"from '{agent}' msg_id {msg_id}: {problem}")
                continue
            if m.sender != agent:
                reject(agent, msg_id, SPOOFED, f"msg_id {msg_id} on the outbox of '{agent}' names sender "
                                               f"'{m.sender[:64]}'")
                continue
            if m.recipient == BROADCAST:
                targets = [cfg.index(r) for r in cfg.broadcast if r != agent]
            elif m.recipient in names:
                targets = [cfg.index(m.recipient)]
            else:
                reject(agent, msg_id, UNKNOWN_RECIPIENT, f"from '{agent}' msg_id {msg_id}: unknown recipient "
                                                         f"'{m.recipient[:64]}'")
                continue
            sent += 1
            for r in targets:
                u = cfg.uniforms[counter % len(cfg.uniforms)]
                counter += 1
                if u < cfg.loss:
                    dropped += 1
                    reasons[LOST] += 1
                    continue
                flights.append(InFlight(t + cfg.latency_s, agent, msg_id, r, m))
        last_taken[i] = max(last_taken[i], int(new[-1].msg_id))

    flights.sort(key=lambda f: (f.arrival, f.sender, f.msg_id, f.recipient))
    due = [f for f in flights if f.arrival <= t + TIME_EPS]
    waiting = tuple(f for f in flights if f.arrival > t + TIME_EPS)
    next_seq = list(state.next_seq)
    arrivals: list[list] = [[] for _ in range(n)]
    for f in due:
        arrivals[f.recipient].append((next_seq[f.recipient], f.message))
        next_seq[f.recipient] += 1
    new_inboxes = tuple(append_window(inboxes[r], arrivals[r], cfg.inbox_capacity) if arrivals[r]
                        else (inboxes[r] if isinstance(inboxes[r], Window) else Window(inboxes[r]))
                        for r in range(n))
    new_state = NetState(
        last_taken=tuple(last_taken), junk=tuple(junk), next_seq=tuple(next_seq), in_flight=waiting,
        loss_counter=counter, sent=sent, delivered=state.delivered + len(due), dropped=dropped,
        malformed=state.malformed + len(rejections), overrun=overrun,
        reasons=tuple(sorted(reasons.items())),
        rejections=(state.rejections + tuple(rejections))[-RECENT_REJECTIONS:])
    return new_state, new_inboxes


def network_metrics(state: NetState) -> dict:
    """messages.{sent,delivered,dropped,malformed,overrun} and malformed counts by reason."""
    out = {"messages.sent": state.sent, "messages.delivered": state.delivered,
           "messages.dropped": state.dropped, "messages.malformed": state.malformed,
           "messages.overrun": state.overrun}
    for reason, count in state.reasons:
        if reason != LOST:
            out[f"messages.malformed_by_reason.{reason.replace(' ', '_')}"] = count
    return out


def _nothing_new(outbox, last_taken: int) -> bool:
    """True when an outbox holds only messages the network has taken already.

    Anything but a window of Messages (junk, None) is left to network_step,
    which counts it."""
    if outbox is None or (isinstance(outbox, tuple) and not outbox):
        return True
    if not isinstance(outbox, tuple):
        return False
    return all(isinstance(m, Message) and type(m.msg_id) is int and m.msg_id <= last_taken for m in outbox)


class Network(LeafSystem):
    """The message bus; see the module docstring for ports and rules."""

    def __init__(self, agents: Sequence[str], latency_s: float, loss: float, seed: int, period: float = 0.05,
                 outbox_capacity: int = 64, *, inbox_capacity: int = 256,
                 broadcast: Sequence[str] | None = None, name: str = "network"):
        super().__init__()
        agents = tuple(agents)
        if len(set(agents)) != len(agents) or any(not a or a == BROADCAST for a in agents):
            raise ValueError(f"agent names must be unique, non-empty and not '*': {agents}")
        if not (latency_s >= 0 and 0 <= loss < 1 and period > 0 and inbox_capacity > 0):
            raise ValueError(f"bad network parameters: latency {latency_s}, loss {loss}, period {period}, "
                             f"inbox_capacity {inbox_capacity}")
        if broadcast is None:
            broadcast = tuple(a for a in agents if a != GM and not a.startswith("phone."))
        unknown = [b for b in broadcast if b not in agents]
        if unknown:
            raise ValueError(f"broadcast agents {unknown} are not network agents")
        self.set_name(name)
        self.period = period
        # The window size agents should give their outboxes (at least what they send per period).
        self.outbox_capacity = outbox_capacity
        self.config = NetConfig(agents, float(latency_s), float(loss), tuple(broadcast), int(inbox_capacity),
                                rng_for(seed, name).random(TABLE_SIZE))
        self._outboxes = [self.DeclareAbstractInputPort(f"{a}.outbox", abstract_value(())) for a in agents]
        self._state_index = self.DeclareAbstractState(abstract_value(NetState.initial(len(agents))))
        self._inbox_index = [self.DeclareAbstractState(abstract_value(Window())) for _ in agents]
        for a, index in zip(agents, self._inbox_index):
            self.DeclareStateOutputPort(f"{a}.inbox", index)
        self.DeclareStateOutputPort("stats", self._state_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def agents(self) -> tuple[str, ...]:
        return self.config.agents

    def _update(self, context, state) -> None:
        outboxes = [eval_or(p, context) for p in self._outboxes]
        current = context.get_abstract_state(self._state_index).get_value()
        if not current.in_flight and all(_nothing_new(box, taken) for box, taken in zip(outboxes, current.last_taken)):
            return NOTHING  # a quiet tick: the state is already the answer
        inboxes = [context.get_abstract_state(i).get_value() for i in self._inbox_index]
        new_state, new_inboxes = network_step(self.config, current, inboxes, outboxes, context.get_time())
        state.get_mutable_abstract_state(self._state_index).set_value(new_state)
        for i, box, old in zip(self._inbox_index, new_inboxes, inboxes):
            if box is not old:
                state.get_mutable_abstract_state(i).set_value(box)

    def net_state(self, context) -> NetState:
        return context.get_abstract_state(self._state_index).get_value()

    def metrics(self, context) -> dict:
        return network_metrics(self.net_state(context))


def network_agents(scenario) -> list[str]:
    """The agents of a scenario: the GM, every robot, and one phone per operator."""
    from troca_drake.systems.general_manager import phone_of
    return [GM] + [r.name for r in scenario.robots] + [phone_of(op.user) for op in scenario.operators]


def add_network(builder, agents: Sequence[str], scenario, *, period: float = 0.05) -> Network:
    """A Network for `agents` with the scenario's latency, loss and seed; robots get broadcasts."""
    robots = tuple(r.name for r in scenario.robots if r.name in agents)
    network = builder.AddSystem(Network(list(agents), scenario.network.latency_s, scenario.network.loss,
                                        scenario.seed, period, broadcast=robots))
    return network


# ---- a scripted agent: a stand-in for a robot or a phone in tests and demos ----------

@dataclass(frozen=True)
class AgentState:
    outbox: Window = Window()
    next_msg_id: int = 1
    next_entry: int = 0            # the next script entry to send
    last_seq: int = 0              # the last inbox delivery_seq handled
    received: tuple = ()           # the most recent messages received

    def __deepcopy__(self, memo):
        return self


class ScriptedAgent(LeafSystem):
    """Sends scripted messages at given simulated times and keeps what it receives.

    `script` is a sequence of (time, message).  A Message gets the agent's name
    as sender, the next msg_id and the send time as sent_at; any other value is
    put on the outbox as it is (to test how the network treats junk).
    `react(message, t) -> list of Message` (pure) may answer what arrives; its
    messages are numbered the same way.

    Ports: input ``inbox``; outputs ``outbox`` and ``received`` (AgentState), from state.
    """

    def __init__(self, name: str, script: Sequence[tuple[float, Any]] = (), period: float = 0.05,
                 outbox_capacity: int = 64, react: Callable[[Message, float], list] | None = None,
                 keep: int = 512):
        super().__init__()
        self.set_name(name)
        self.agent = name
        self.script = tuple(sorted(script, key=lambda e: e[0]))
        self.capacity = outbox_capacity
        self.react = react
        self.keep = keep
        self._inbox = self.DeclareAbstractInputPort("inbox", abstract_value(()))
        self._outbox_index = self.DeclareAbstractState(abstract_value(Window()))
        self._state_index = self.DeclareAbstractState(abstract_value(AgentState()))
        self.DeclareStateOutputPort("outbox", self._outbox_index)
        self.DeclareStateOutputPort("received", self._state_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _number(self, item: Any, msg_id: int, t: float) -> Any:
        if isinstance(item, Message):
            return replace(item, msg_id=msg_id, sender=self.agent, sent_at=t)
        return item

    def _update(self, context, state) -> None:
        t = context.get_time()
        s: AgentState = context.get_abstract_state(self._state_index).get_value()
        inbox = eval_or(self._inbox, context, ())
        fresh = [m for seq, m in inbox if seq > s.last_seq]
        last_seq = max([s.last_seq] + [seq for seq, _ in inbox])
        out: list = []
        entry = s.next_entry
        while entry < len(self.script) and self.script[entry][0] <= t + TIME_EPS:
            out.append(self.script[entry][1])
            entry += 1
        if self.react is not None:
            for m in fresh:
                out.extend(self.react(m, t))
        msg_id = s.next_msg_id
        numbered = []
        for item in out:
            numbered.append(self._number(item, msg_id, t))
            msg_id += 1
        outbox = append_window(s.outbox, numbered, self.capacity)
        new = AgentState(outbox, msg_id, entry, last_seq, (s.received + tuple(fresh))[-self.keep:])
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        state.get_mutable_abstract_state(self._outbox_index).set_value(outbox)

    def received(self, context) -> tuple[Message, ...]:
        return context.get_abstract_state(self._state_index).get_value().received
