"""The human operators' smartphone application (paper 3 and 5.4).

Every operator's phone is a network agent, `phone.<user>`.  It logs in with the
operator's password (the simulation derives it from the seed; now and then an
operator mistypes it first), keeps pinging the General Manager while its owner
is on the floor, and stops when they leave for a while (seeded Poisson
breaks, `absence_schedule`).  When a new package appears at the operator's
cell, its phone registers it with its destination and the time it was seen
there (`seen_at`: a registry that has placed it since answers package_info
instead of taking a late or repeated registration, say one made on return
from a break); when the GM announces a delivery to the operator's cell, the phone
acknowledges receipt; when the GM asks for advice, the operator answers: at
once on the GM's own questions, and after a human-like seeded delay
(`HELP_DELAY`, 10-40 s) on a robot's help question (an advice_request naming
the robot), mostly with its first option.  With `operator_messages_per_hour`
above 0 an operator now and then writes to a robot (`operator_message`,
"status?" or "where is package N?") at seeded Poisson times; the robot's
`operator_reply` is counted.

Ports (one system for every phone):
  inputs   arrivals (abstract tuple of demand.Arrival), <agent>.inbox per phone
  outputs  <agent>.outbox per phone (message windows, from state)
"""

from __future__ import annotations

from troca_drake import messages as msg
from troca_drake.interfaces import abstract_value, value_type, replace
from troca_drake.leaf import LeafSystem, eval_or
from troca_drake.messages import GM, Window, append_window
from troca_drake.noise import rng_for
from troca_drake.scenario import Scenario
from troca_drake.systems.general_manager import operator_password, phone_of

PING_PERIOD = 10.0          # s between pings while on the floor
MISTYPE_PROBABILITY = 0.2   # chance an operator mistypes the password at a login
# Operators leave the floor for a while now and then (their phone stops pinging): a seeded
# Poisson stream per operator, drawn in time order, so a shorter run is a prefix of a longer one.
BREAKS_PER_HOUR = 1.0
ABSENCE = (60.0, 240.0)     # s, the range of an absence
OUTBOX_CAPACITY = 64
# A registration the GM rejects (say the package it expects at the spot is being
# picked right now) is sent again this much later, up to REGISTER_TRIES times.
REGISTER_RETRY = 10.0       # s
REGISTER_TRIES = 12
# A robot's help question is answered after a seeded delay, with the first option
# this often (else one of the others, uniformly).
HELP_DELAY = (10.0, 40.0)   # s
HELP_FIRST_OPTION = 0.8
MAX_OPERATOR_MESSAGES = 10000   # per operator and run


def help_answer_plan(seed: int, user: str, advice_id: int, options: tuple) -> tuple[float, str]:
    """(delay s, choice) of `user` answering the robot's help question `advice_id`: seeded, deterministic."""
    u = rng_for(seed, f"phones.help.{user}.{int(advice_id)}").random(2)
    delay = round(HELP_DELAY[0] + u[0] * (HELP_DELAY[1] - HELP_DELAY[0]), 1)
    options = tuple(options) or ("wait",)
    if len(options) == 1 or u[1] < HELP_FIRST_OPTION:
        return delay, options[0]
    others = options[1:]
    k = min(int((u[1] - HELP_FIRST_OPTION) / (1.0 - HELP_FIRST_OPTION) * len(others)), len(others) - 1)
    return delay, others[k]


def absence_schedule(seed: int, user: str, duration: float,
                     rate_per_hour: float = BREAKS_PER_HOUR) -> tuple[tuple[float, float], ...]:
    """((start, length), ...) of `user`'s absences from the floor before `duration`: seeded, and
    independent of `duration` up to it."""
    if rate_per_hour <= 0:
        return ()
    rng = rng_for(seed, f"phones.absences.{user}")
    out, t = [], 0.0
    while True:
        t += float(rng.exponential(3600.0 / rate_per_hour))
        length = round(ABSENCE[0] + float(rng.random()) * (ABSENCE[1] - ABSENCE[0]), 1)
        if t >= duration:
            return tuple(out)
        out.append((round(t, 1), length))
        t += length


def operator_message_schedule(seed: int, user: str, rate_per_hour: float, duration: float, robots, tags):
    """((time, robot, text), ...): when `user` writes to which robot, a seeded Poisson process."""
    if rate_per_hour <= 0 or not robots or duration <= 0:
        return ()
    rng = rng_for(seed, f"phones.operator_messages.{user}")
    out, t = [], 0.0
    while len(out) < MAX_OPERATOR_MESSAGES:
        t += float(rng.exponential(3600.0 / rate_per_hour))
        if t >= duration:
            break
        robot = robots[int(rng.integers(len(robots)))]
        ask_package = bool(rng.random() < 0.5) and bool(tags)
        tag = tags[int(rng.integers(len(tags)))] if tags else 0
        out.append((round(t, 1), robot, f"where is package {tag}?" if ask_package else "status?"))
    return tuple(out)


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
    # Help questions to answer: (answer_at, advice_id, choice), by time.
    answers: tuple = ()
    operator_messages: int = 0    # scheduled operator messages handled (sent, or skipped while away)
    operator_replies: int = 0     # operator_reply messages received


@value_type
class PhonesState:
    phones: tuple[Phone, ...]
    sent: int = 0


class OperatorPhones(LeafSystem):
    """All operators' phones (see module doc)."""

    def __init__(self, scenario: Scenario, period: float = 0.5, operator_messages_per_hour: float = 0.0):
        super().__init__()
        self.set_name("operator_phones")
        self._seed = scenario.seed
        self._ops = tuple(scenario.operators)
        self._agents = tuple(phone_of(op.user) for op in self._ops)
        rng = rng_for(scenario.seed, "phones")
        draws = rng.random((len(self._ops), 2))
        # Per operator: when they first log in, and whether they mistype the password.
        self._login_at = tuple(1.0 + 4.0 * d[0] for d in draws)
        self._mistype = tuple(bool(d[1] < MISTYPE_PROBABILITY) for d in draws)
        self._absences = tuple(absence_schedule(scenario.seed, op.user, scenario.duration) for op in self._ops)
        robots = tuple(r.name for r in scenario.robots)
        tags = tuple(int(p.tag) for p in scenario.packages)
        self.operator_messages_per_hour = float(operator_messages_per_hour)
        self._chats = tuple(operator_message_schedule(scenario.seed, op.user, self.operator_messages_per_hour,
                                                      scenario.duration, robots, tags) for op in self._ops)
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
        return t >= self._login_at[k] and not any(start <= t < start + length for start, length in self._absences[k])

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
        answers = list(phone.answers)
        replies = phone.operator_replies
        for m in fresh:
            if m.kind == "package_info":   # the GM applied the registration, or knows better (stale, duplicate)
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
            elif m.kind == "advice_request" and logged_in and m.get("robot") is not None:
                # A robot's help question: the operator reads it and answers a little later.
                aid = m.get("advice_id")
                if all(a[1] != aid for a in answers):
                    delay, choice = help_answer_plan(self._seed, op.user, aid, m.get("options"))
                    answers.append((t + delay, aid, choice))
            elif m.kind == "operator_reply":
                replies += 1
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
        if logged_in and here:
            due = [a for a in answers if a[0] <= t]
            for _, aid, choice in sorted(due):
                send("advice", advice_id=aid, choice=choice)
            answers = [a for a in answers if a[0] > t]
        chats, schedule = phone.operator_messages, self._chats[k]
        while chats < len(schedule) and schedule[chats][0] <= t:
            if logged_in and here:
                _, robot, text = schedule[chats]
                send("operator_message", robot=robot, text=text)
            chats += 1

        def register(index: int, tries: int) -> None:
            arrival = arrivals[index]
            msg_id = phone.next_msg_id + len(out)
            send("register_package", tag=arrival.tag, contents=arrival.contents,
                 location=arrival.location, destination=arrival.destination, seen_at=arrival.time)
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
                      mistyped=mistyped, pending=tuple(sorted(pending.values())), answers=tuple(sorted(answers)),
                      operator_messages=chats, operator_replies=replies)
        return new, out

    def _cell_has_operator(self, cell: str, t: float) -> bool:
        return any(op.cell == cell and self.present(k, t) for k, op in enumerate(self._ops))

    def _update(self, context, state):
        t = context.get_time()
        current: PhonesState = context.get_abstract_state(int(self._state)).get_value()
        arrivals = eval_or(self._arrivals, context, ())
        phones, sent = list(current.phones), current.sent
        for k, port in enumerate(self._inboxes):
            inbox = eval_or(port, context, ())
            phones[k], out = self.phone_step(k, phones[k], t, inbox, arrivals)
            if out:
                outbox = context.get_abstract_state(int(self._outboxes[k])).get_value()
                state.get_mutable_abstract_state(int(self._outboxes[k])).set_value(
                    append_window(outbox, out, OUTBOX_CAPACITY))
                sent += len(out)
        state.get_mutable_abstract_state(int(self._state)).set_value(PhonesState(tuple(phones), sent))
