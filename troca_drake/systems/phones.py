"""The human operators' smartphone application (paper 3 and 5.4).

Every operator's phone is a network agent, `phone.<user>`.  It logs in with the
operator's password (the simulation derives it from the seed; now and then an
operator mistypes it first), keeps pinging the General Manager while its owner
is on the floor, and stops when they leave for a while.  When a new package
appears at the operator's cell, its phone registers it with its destination;
when the GM announces a delivery to the operator's cell, the phone
acknowledges receipt; when the GM asks for advice, the operator answers.

Ports (one system for every phone):
  inputs   arrivals (abstract tuple of demand.Arrival), <agent>.inbox per phone
  outputs  <agent>.outbox per phone (message windows, from state)
"""

from __future__ import annotations

from dataclasses import replace

from pydrake.systems.framework import LeafSystem

from troca_drake import messages as msg
from troca_drake.interfaces import abstract_value, value_type
from troca_drake.messages import GM, Window, append_window
from troca_drake.noise import rng_for
from troca_drake.scenario import Scenario
from troca_drake.systems.general_manager import operator_password, phone_of

PING_PERIOD = 10.0          # s between pings while on the floor
MISTYPE_PROBABILITY = 0.2   # chance an operator mistypes the password at a login
# Some operators leave the floor once for a while (their phone stops pinging).
LEAVE_PROBABILITY = 0.5
ABSENCE = (60.0, 240.0)     # s, the range of an absence
OUTBOX_CAPACITY = 64
# A registration the GM rejects (say the package it expects at the spot is being
# picked right now) is sent again this much later, up to REGISTER_TRIES times.
REGISTER_RETRY = 10.0       # s
REGISTER_TRIES = 12


@value_type
class Phone:
    user: str
    logged_in: bool = False
    login_sent_at: float = -1.0
    last_ping: float = -1e9
    next_msg_id: int = 1
    last_seq: int = 0             # last inbox delivery handled
    registered: int = 0           # arrivals handled (index into the arrivals tuple)
    mistyped: bool = False
    # Registrations awaiting the GM's answer: (msg_id, arrival index, retry_at or -1, tries).
    pending: tuple = ()


@value_type
class PhonesState:
    phones: tuple[Phone, ...]
    sent: int = 0


class OperatorPhones(LeafSystem):
    """All operators' phones (see module doc)."""

    def __init__(self, scenario: Scenario, period: float = 0.5):
        super().__init__()
        self.set_name("operator_phones")
        self._seed = scenario.seed
        self._ops = tuple(scenario.operators)
        self._agents = tuple(phone_of(op.user) for op in self._ops)
        rng = rng_for(scenario.seed, "phones")
        draws = rng.random((len(self._ops), 4))
        # Per operator: when they first log in, whether they mistype, and an absence.
        self._login_at = tuple(1.0 + 4.0 * d[0] for d in draws)
        self._mistype = tuple(bool(d[1] < MISTYPE_PROBABILITY) for d in draws)
        self._absence = tuple(
            (round(0.2 * scenario.duration + d[2] * 0.5 * scenario.duration, 1),
             round(ABSENCE[0] + d[3] * (ABSENCE[1] - ABSENCE[0]), 1)) if d[3] < LEAVE_PROBABILITY else None
            for d in draws)
        self._arrivals = self.DeclareAbstractInputPort("arrivals", abstract_value(()))
        self._inboxes = [self.DeclareAbstractInputPort(f"{a}.inbox", abstract_value(())) for a in self._agents]
        self._state = self.DeclareAbstractState(abstract_value(PhonesState(tuple(Phone(op.user) for op in self._ops))))
        self._outboxes = [self.DeclareAbstractState(abstract_value(Window())) for _ in self._agents]
        for agent, index in zip(self._agents, self._outboxes):
            self.DeclareStateOutputPort(f"{agent}.outbox", index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def agents(self) -> tuple[str, ...]:
        return self._agents

    def present(self, k: int, t: float) -> bool:
        absence = self._absence[k]
        return t >= self._login_at[k] and not (absence and absence[0] <= t < absence[0] + absence[1])

    def phone_step(self, k: int, phone: Phone, t: float, inbox, arrivals) -> tuple[Phone, list]:
        """One cycle of operator k's phone: (new phone state, messages to send)."""
        op, agent = self._ops[k], self._agents[k]
        out: list = []

        def send(kind: str, **fields):
            out.append(msg.make(kind, agent, GM, phone.next_msg_id + len(out), t, **fields))

        fresh = [m for seq, m in inbox if seq > phone.last_seq]
        last_seq = max([phone.last_seq] + [seq for seq, _ in inbox])
        logged_in, mistyped = phone.logged_in, phone.mistyped
        pending = {entry[0]: entry for entry in phone.pending}
        for m in fresh:
            if m.kind == "package_info":   # the GM's answer to a registration it applied
                for key in [k for k, e in pending.items() if e[1] < len(arrivals) and arrivals[e[1]].tag == m.get("tag")]:
                    del pending[key]
            elif m.kind in ("accepted", "rejected") and m.get("about") == "register_package":
                entry = pending.pop(m.get("ref_msg_id"), None)
                if entry is not None and m.kind == "rejected" and entry[3] < REGISTER_TRIES:
                    pending[entry[0]] = (entry[0], entry[1], t + REGISTER_RETRY, entry[3])
            elif m.kind == "login_ok":
                logged_in = True
            elif m.kind == "login_failed":
                logged_in = False
            elif m.kind == "notification" and logged_in:
                send("acknowledge", tag=m.get("tag"))
            elif m.kind == "advice_request" and logged_in:
                options = m.get("options") or ("wait",)
                send("advice", advice_id=m.get("advice_id"), choice=options[0])
        here = self.present(k, t)
        last_ping, login_sent_at = phone.last_ping, phone.login_sent_at
        if here and not logged_in and t - login_sent_at > 5.0:
            wrong = self._mistype[k] and not mistyped
            password = operator_password(self._seed, op.user) + ("x" if wrong else "")
            send("login", user=op.user, password=password)
            mistyped = mistyped or wrong
            login_sent_at = t
        elif here and logged_in and t - last_ping >= PING_PERIOD:
            send("ping")
            last_ping = t
        registered = phone.registered

        def register(index: int, tries: int) -> None:
            arrival = arrivals[index]
            msg_id = phone.next_msg_id + len(out)
            send("register_package", tag=arrival.tag, contents=arrival.contents,
                 location=arrival.location, destination=arrival.destination)
            pending[msg_id] = (msg_id, index, -1.0, tries + 1)

        if logged_in and here:
            for index in range(registered, len(arrivals)):
                arrival = arrivals[index]
                # The operator of the arrival's cell registers it; a supervisor covers cells with no one.
                if arrival.cell == op.cell or (op.role == "supervisor" and not self._cell_has_operator(arrival.cell, t)):
                    register(index, 0)
            registered = len(arrivals)
            for msg_id, index, retry_at, tries in sorted(pending.values()):
                if 0 <= retry_at <= t:
                    del pending[msg_id]
                    register(index, tries)
        new = replace(phone, logged_in=logged_in, login_sent_at=login_sent_at, last_ping=last_ping,
                      next_msg_id=phone.next_msg_id + len(out), last_seq=last_seq, registered=registered,
                      mistyped=mistyped, pending=tuple(sorted(pending.values())))
        return new, out

    def _cell_has_operator(self, cell: str, t: float) -> bool:
        return any(op.cell == cell and self.present(k, t) for k, op in enumerate(self._ops))

    def _update(self, context, state):
        t = context.get_time()
        current: PhonesState = context.get_abstract_state(int(self._state)).get_value()
        arrivals = self._arrivals.Eval(context) if self._arrivals.HasValue(context) else ()
        phones, sent = list(current.phones), current.sent
        for k, port in enumerate(self._inboxes):
            inbox = port.Eval(context) if port.HasValue(context) else ()
            phones[k], out = self.phone_step(k, phones[k], t, inbox, arrivals)
            if out:
                outbox = context.get_abstract_state(int(self._outboxes[k])).get_value()
                state.get_mutable_abstract_state(int(self._outboxes[k])).set_value(
                    append_window(outbox, out, OUTBOX_CAPACITY))
                sent += len(out)
        state.get_mutable_abstract_state(int(self._state)).set_value(PhonesState(tuple(phones), sent))
