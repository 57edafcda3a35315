"""One agent's Zenoh session: publish its outputs, collect its in-neighbours'.

:class:`AgentLink` holds agent j's session.  It

* publishes y_{j,k} with :meth:`publish` (a ``put`` under
  ``masilc/<run-id>/<k>/<j>``) and answers queries for any message it has
  published (a queryable on its own keys), so a neighbour that started
  late or was restarted gets what it missed;
* subscribes to its in-neighbours' keys only, ``masilc/*/*/<i>`` for each
  in-neighbour i (Zenoh delivers nothing else: a non-neighbour's key is
  never accepted), and keeps each message until it is consumed;
* counts and ignores, by class, what it cannot use (see :data:`IGNORED`).

:meth:`collect` waits for the messages of iteration k from a set of
senders until a deadline, asking the senders' queryables for what has not
come after a short while, and returns what arrived.

A supervisor's shared numbers (:mod:`masilc.deploy.shared`) travel as
``shared`` messages under ``masilc/<run-id>/shared/<k>.<tag>/<j>``
(:meth:`publish_shared`, :meth:`collect_shared`): a max-consensus floods
along the links both ways, so these (and only these) are also accepted from
the out-neighbours.  With ``members`` (M, for a max-consensus shared
run-wide) the link also subscribes to ``masilc/<run-id>/all/*/*``, the one
stated exception to "in-neighbours only": it accepts there the
``<call>.all`` messages of every member of the run (a sender 0..M − 1 other
than itself, under its own key, of this run id) and nothing else.

The outputs travel as the data plane: the ``[faults]`` loss pattern drops
them at reception and a missed deadline is handled by its policy.  A
supervisor needs the neighbours' outputs of the trial itself (its measure
is the nominal ξ_j, eq. 3.12), so :meth:`fetch` is the control plane's way
to them: it asks the senders' queryables for the outputs of iteration k
that did not arrive, again until each has answered or its deadline passes,
whatever the loss pattern did to the published message.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from masilc.deploy import wire
from masilc.errors import MasilcError

__all__ = ["AgentLink", "IGNORED", "RunStopped"]

#: Classes of messages counted and ignored: ``duplicate`` (a second message for the same
#: sender and iteration), ``stale`` (an iteration already consumed), ``other_run`` (another
#: run id), ``foreign`` (a header naming a sender that is not the key's, or not an
#: in-neighbour), ``unparseable`` (not a masilc message), ``pattern`` (dropped at reception by
#: the [faults] loss pattern).
IGNORED = ("duplicate", "stale", "other_run", "foreign", "unparseable", "pattern")
class RunStopped(MasilcError):
    """Another agent said the run stopped with an error (a "fail" message); ``why`` is its one line."""

    def __init__(self, why: str):
        super().__init__(f"the run stopped: {why}")
        self.why = why


#: Seconds without a message before a sender's queryable is asked, and between two asks.
ASK_AFTER = 0.05
ASK_EVERY = 0.25


class AgentLink:
    """Agent ``agent``'s messaging over a Zenoh session.

    Parameters
    ----------
    run_id : str
    agent : int
        j, 0-based.
    senders : sequence of int
        Its in-neighbours (over every graph it may use).
    config : zenoh.Config
        From :func:`masilc.deploy.endpoints.session_config`.
    horizon : int
        N: the length of every output message.
    receivers : sequence of int
        Its out-neighbours, whose "done" it waits for before it leaves (:meth:`finish`).
    members : int, optional
        M: the run's agents, whose run-wide shared numbers it accepts (none without it).
    """

    def __init__(self, run_id: str, agent: int, senders, config, horizon: int, receivers=(), members=None):
        self.run_id = wire.check_run_id(run_id)
        self.agent = int(agent)
        self.senders = frozenset(int(i) for i in senders)
        self.horizon = int(horizon)
        self._cond = threading.Condition()
        self._inbox: dict[tuple[int, int], np.ndarray] = {}
        self._stops: dict[int, int] = {}          # sender -> the iteration after which it stopped
        self._consumed: dict[int, int] = {}       # sender -> last iteration consumed from it
        self._seen: set[tuple[int, int]] = set()  # (k, sender) of every output accepted
        self._dropping: set[tuple[int, int]] = set()   # (k, sender) to drop at reception
        self._published: dict[int, bytes] = {}   # k -> my message (served to queries)
        self._stop_message: bytes | None = None
        self._done_message: bytes | None = None
        self._fail_message: bytes | None = None
        self.failure: str | None = None          # the first "fail" heard: why the run stopped
        self._done: set[int] = set()              # out-neighbours that said they are done
        self._shared_inbox: dict[tuple[int, str, int], np.ndarray] = {}   # (k, tag, sender) -> numbers
        self._shared_seen: set[tuple[int, str, int]] = set()
        self._published_shared: dict[tuple[int, str], bytes] = {}
        self._fetched: dict[tuple[int, int], np.ndarray] = {}   # (k, sender) -> an output asked for again
        self._fetch_consumed: dict[int, int] = {}   # sender -> last iteration fetched from it
        self.ignored = dict.fromkeys(IGNORED, 0)
        self.received = 0
        self.sent = 0
        self.asked = 0
        self.shared_sent = 0
        self.shared_received = 0
        self.fetched = 0
        self._awaited: tuple[dict, set] | None = None   # the slots a waiting thread awaits (_wait)
        self._usual: dict[str, float] = {}              # seconds a kind of message usually takes to come
        self._patience: dict[str, float] = {}           # seconds before its senders are asked
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise MasilcError(f"agent {self.agent + 1}: cannot open the Zenoh session ({_first_line(exc)})") from None
        self._subscribers = [self._session.declare_subscriber(f"masilc/*/*/{i}", self._on_sample)
                             for i in sorted(self.senders)]
        self._queryable = self._session.declare_queryable(wire.run_keys(self.run_id, self.agent), self._on_query)
        self.receivers = frozenset(int(i) for i in receivers)
        self.neighbours = self.senders | self.receivers
        # declared now, not at the end: an out-neighbour's "done" may come long before this agent's
        self._subscribers += [self._session.declare_subscriber(f"masilc/{self.run_id}/done/{i}", self._on_sample)
                              for i in sorted(self.receivers - self.senders)]
        self._subscribers += [self._session.declare_subscriber(f"masilc/{self.run_id}/shared/*/{i}", self._on_sample)
                              for i in sorted(self.neighbours)]
        self._shared_queryable = self._session.declare_queryable(f"masilc/{self.run_id}/shared/*/{self.agent}",
                                                                 self._on_query)
        self.members = None if members is None else int(members)
        self._run_queryable = None
        if self.members is not None:   # the run-wide numbers: every member's, on the run's own key space
            self._subscribers.append(self._session.declare_subscriber(wire.run_wide_keys(self.run_id), self._on_sample))
            self._run_queryable = self._session.declare_queryable(f"masilc/{self.run_id}/all/*/{self.agent}",
                                                                  self._on_query)
        # a run that stops with an error: heard from every member (run-wide) or from the neighbours, who pass it on
        failing = ["*"] if self.members is not None else sorted(self.receivers - self.senders)   # (in-neighbours:
        # their keys are subscribed to already)
        self._subscribers += [self._session.declare_subscriber(f"masilc/{self.run_id}/fail/{i}", self._on_sample)
                              for i in failing]

    @property
    def session(self):
        """The agent's Zenoh session (its commissioning requests travel on it: :mod:`masilc.deploy.commission`)."""
        return self._session

    # -- receiving -------------------------------------------------------
    def _on_sample(self, sample) -> None:
        try:
            self._accept(sample.payload.to_bytes(), str(sample.key_expr))
        except Exception:   # never let a bad message reach Zenoh's thread
            with self._cond:
                self.ignored["unparseable"] += 1

    def _accept(self, data: bytes, key: str) -> None:
        parts = key.split("/")
        msg = None
        if not (len(parts) >= 4 and parts[1] != self.run_id):
            try:                 # parsed before the lock is taken: the waiting thread is not held up by it
                msg = wire.decode(data)
            except wire.WireError:
                with self._cond:
                    self.ignored["unparseable"] += 1
                return
        with self._cond:
            if msg is None:
                self.ignored["other_run"] += 1
                return
            if msg.run != self.run_id:
                self.ignored["other_run"] += 1
                return
            if msg.kind == "done":
                if key == wire.message_key(msg):
                    self._done.add(msg.agent)
                    self._cond.notify_all()
                return
            if msg.agent == self.agent and (msg.kind == "fail" or msg.tag.endswith(".all")):
                return           # its own, delivered back by Zenoh to its run-wide subscription: not a message to it
            if msg.kind == "fail":
                member = self.members is not None and msg.agent < self.members
                if key != wire.message_key(msg) or not (member or msg.agent in self.neighbours):
                    self.ignored["foreign"] += 1
                elif self.failure is not None:
                    self.ignored["duplicate"] += 1
                else:
                    self.failure = msg.why
                    self._cond.notify_all()
                return
            if msg.kind == "shared":
                if msg.tag.endswith(".all"):   # run-wide: from any member of the run, under its own key
                    sender_ok = self.members is not None and msg.agent < self.members
                else:
                    sender_ok = msg.agent in self.neighbours
                if key != wire.message_key(msg) or not sender_ok:
                    self.ignored["foreign"] += 1
                    return
                slot = (msg.k, msg.tag, msg.agent)
                if slot in self._shared_seen:
                    self.ignored["duplicate"] += 1
                else:
                    self._shared_seen.add(slot)
                    self._shared_inbox[slot] = msg.values
                    self.shared_received += 1
                    self._arrived(self._shared_inbox, slot)
                return
            if key != wire.message_key(msg) or msg.agent not in self.senders:
                self.ignored["foreign"] += 1
                return
            if msg.kind == "stop":
                if msg.agent in self._stops:
                    self.ignored["duplicate"] += 1
                else:
                    self._stops[msg.agent] = msg.k
                    self._cond.notify_all()
                return
            if msg.values.size != self.horizon:
                self.ignored["unparseable"] += 1
                return
            slot = (msg.k, msg.agent)
            if slot in self._seen:
                self.ignored["duplicate"] += 1
            elif slot in self._dropping:       # early or late, the loss pattern drops it
                self.ignored["pattern"] += 1
                self._dropping.discard(slot)
                self._seen.add(slot)
            elif msg.k <= self._consumed.get(msg.agent, -1):
                self.ignored["stale"] += 1     # too late: that iteration is over
            else:
                self._inbox[slot] = msg.values
                self._seen.add(slot)
                self.received += 1
                self._arrived(self._inbox, slot)

    def drop_at_reception(self, k: int, senders) -> None:
        """Messages of iteration k from ``senders`` are dropped when they come (the loss pattern)."""
        with self._cond:
            for i in senders:
                slot = (int(k), int(i))
                if self._inbox.pop(slot, None) is not None:
                    self.received -= 1
                    self.ignored["pattern"] += 1
                else:
                    self._dropping.add(slot)

    def collect(self, k: int, senders, deadline: float) -> tuple[dict[int, np.ndarray], dict[int, int]]:
        """Wait until every sender's message of iteration k has come, or until ``deadline``
        (``time.monotonic()`` seconds).

        Returns ``(outputs, stops)``: the outputs that came, by sender, and the
        senders that stopped before iteration k (sender -> its last iteration).
        Everything of iteration k and earlier from these senders counts as consumed.
        """
        k = int(k)
        wanted = {int(i) for i in senders}
        with self._cond:
            self._wait(self._inbox, lambda: [(k, i) for i in wanted
                                             if (k, i) not in self._inbox and self._stops.get(i, k) >= k],
                       lambda missing: self._ask(k, [i for _, i in missing]), deadline, "outputs")
            got = {i: self._inbox.pop((k, i)) for i in wanted if (k, i) in self._inbox}
            stops = {i: s for i, s in self._stops.items() if i in wanted and s < k}
            for i in wanted:
                self._consumed[i] = max(self._consumed.get(i, -1), k)
            for slot in [s for s in self._inbox if s[0] <= k and s[1] in wanted]:
                del self._inbox[slot]
                self.ignored["stale"] += 1
        return got, stops

    def collect_shared(self, k: int, tag: str, senders, deadline: float) -> dict[int, np.ndarray]:
        """Wait until every sender's shared message (k, tag) has come, or until ``deadline``; what came."""
        k = int(k)
        wanted = {int(i) for i in senders}

        def ask(missing):
            for _, _, i in missing:
                self.asked += 1
                self._get(wire.shared_key(self.run_id, k, tag, i))

        with self._cond:
            self._wait(self._shared_inbox, lambda: [(k, tag, i) for i in wanted if (k, tag, i) not in self._shared_inbox],
                       ask, deadline, "shared")
            return {i: self._shared_inbox.pop((k, tag, i)) for i in wanted if (k, tag, i) in self._shared_inbox}

    def fetch(self, k: int, senders, deadline: float) -> dict[int, np.ndarray]:
        """The outputs y_{i,k} of ``senders``, asked of their queryables (the control plane, which the loss
        pattern does not touch) at once, then again every ``ASK_EVERY`` seconds until each has come or
        ``deadline`` passes; what came, by sender."""
        k = int(k)
        wanted = {int(i) for i in senders}

        def ask(missing):
            for _, i in missing:
                self.asked += 1
                try:
                    self._session.get(wire.output_key(self.run_id, k, i), self._on_fetched, timeout=ASK_EVERY)
                except Exception:   # a failed query is an answer that has not come yet
                    pass

        with self._cond:
            self._wait(self._fetched, lambda: [(k, i) for i in sorted(wanted) if (k, i) not in self._fetched],
                       ask, deadline, None)
            got = {i: self._fetched.pop((k, i)) for i in wanted if (k, i) in self._fetched}
            for i in wanted:   # a second answer to the same question comes too late to be kept
                self._fetch_consumed[i] = max(self._fetch_consumed.get(i, -1), k)
            return got

    def _wait(self, store: dict, missing, ask, deadline: float, kind: str | None) -> None:
        """With the lock held: wait until ``missing()`` (the slots of ``store`` still awaited) is empty or
        ``deadline`` passes, calling ``ask(missing)`` without the lock when the senders' queryables are to
        be asked (at once when ``kind`` is None, else after this kind's patience), then every ``ASK_EVERY``.

        The receiving thread wakes this one only when the last awaited slot comes (or a stop does), not
        at every message; the patience is ``ASK_AFTER`` or twice the usual wait for this kind of message
        when that is longer (at most ``ASK_EVERY``): a query is for a message that was missed, and on a
        busy machine the published one is usually on its way.
        """
        start = time.monotonic()
        next_ask = start if kind is None else start + self._patience.get(kind, ASK_AFTER)
        try:
            while True:
                if self.failure is not None:   # another agent stopped the run: nothing more will come
                    raise RunStopped(self.failure)
                left = missing()
                now = time.monotonic()
                if not left or now >= deadline:
                    break
                if now >= next_ask:
                    self._cond.release()
                    try:
                        ask(left)
                        # a "fail" sent before this link listened is served by the failing agent's queryable
                        self._get(f"masilc/{self.run_id}/fail/*")
                    finally:
                        self._cond.acquire()
                    next_ask = now + ASK_EVERY
                    continue
                self._awaited = (store, set(left))
                self._cond.wait(min(deadline, next_ask) - now)
        finally:
            self._awaited = None
        if kind is not None and not left:    # what a message of this kind usually takes to come
            took = time.monotonic() - start
            usual = self._usual.get(kind, took)
            self._usual[kind] = usual = usual + 0.25 * (took - usual)
            self._patience[kind] = min(ASK_EVERY, max(ASK_AFTER, 2.0 * usual))

    def _arrived(self, store: dict, slot) -> None:
        """With the lock held: ``slot`` of ``store`` came; wake the waiting thread if it was the last it awaits."""
        awaited = self._awaited
        if awaited is not None and awaited[0] is store and slot in awaited[1]:
            awaited[1].discard(slot)
            if not awaited[1]:
                self._cond.notify_all()

    def _on_fetched(self, reply) -> None:
        """A reply to :meth:`fetch`: kept when it is the output of an in-neighbour of this run."""
        try:
            if reply.ok is None:
                return
            key = str(reply.ok.key_expr)
            msg = wire.decode(reply.ok.payload.to_bytes(), key)
            with self._cond:
                if (msg.run != self.run_id or msg.kind != "output" or msg.agent not in self.senders
                        or msg.values.size != self.horizon):
                    self.ignored["foreign"] += 1
                    return
                slot = (msg.k, msg.agent)
                if slot not in self._fetched and msg.k > self._fetch_consumed.get(msg.agent, -1):
                    self._fetched[slot] = msg.values
                    self.fetched += 1
                    self._arrived(self._fetched, slot)
        except Exception:
            with self._cond:
                self.ignored["unparseable"] += 1

    def _ask(self, k: int, senders) -> None:
        """Ask the senders' queryables for their messages of iteration k (and their stop)."""
        for i in senders:
            self.asked += 1
            for key in (wire.output_key(self.run_id, k, i), wire.stop_key(self.run_id, i)):
                self._get(key)

    def _get(self, key: str) -> None:
        """Ask for ``key``; the replies are accepted as they come (the caller does not wait for them)."""
        try:
            self._session.get(key, self._on_reply, timeout=ASK_EVERY)
        except Exception:   # a failed query is a message that has not come yet
            pass

    def _on_reply(self, reply) -> None:
        try:
            if reply.ok is not None:
                self._accept(reply.ok.payload.to_bytes(), str(reply.ok.key_expr))
        except Exception:
            with self._cond:
                self.ignored["unparseable"] += 1

    # -- sending ---------------------------------------------------------
    def publish(self, k: int, values: np.ndarray) -> None:
        """Publish y_{j,k} (and keep it for queries)."""
        data = wire.encode(wire.Message(self.run_id, int(k), self.agent, "output", np.asarray(values, float)))
        with self._cond:
            self._published[int(k)] = data
        self._session.put(wire.output_key(self.run_id, k, self.agent), data)
        self.sent += 1

    def publish_shared(self, k: int, tag: str, values) -> None:
        """Publish shared numbers of iteration k under ``tag`` (and keep them for queries)."""
        msg = wire.Message(self.run_id, int(k), self.agent, "shared", np.asarray(values, float).reshape(-1), tag)
        data = wire.encode(msg)
        with self._cond:
            self._published_shared[(int(k), tag)] = data
        self._session.put(wire.message_key(msg), data)
        self.shared_sent += 1

    def keep_shared(self, k: int, tag: str, values) -> None:
        """Serve shared numbers to queries without publishing them again (after a restart)."""
        msg = wire.Message(self.run_id, int(k), self.agent, "shared", np.asarray(values, float).reshape(-1), tag)
        with self._cond:
            self._published_shared[(int(k), tag)] = wire.encode(msg)

    def keep(self, k: int, values: np.ndarray) -> None:
        """Serve y_{j,k} to queries without publishing it again (after a restart)."""
        data = wire.encode(wire.Message(self.run_id, int(k), self.agent, "output", np.asarray(values, float)))
        with self._cond:
            self._published[int(k)] = data

    def publish_failure(self, why: str, linger: float = 0.5) -> None:
        """Say that the run stopped with an error, ``why`` (one line), once; then keep the session open for
        ``linger`` seconds, so that the message leaves before the agent does (and is served to queries)."""
        with self._cond:
            if self._fail_message is not None:
                return
            why = " ".join(str(why).split())
            why = why if len(why) <= wire.MAX_WHY else why[:wire.MAX_WHY - 3] + "..."
            why = "".join(c if c.isprintable() else "?" for c in why)
            data = wire.encode(wire.Message(self.run_id, 0, self.agent, "fail", np.zeros(0), why=why))
            self._fail_message = data
        try:
            self._session.put(f"masilc/{self.run_id}/fail/{self.agent}", data)
            self.sent += 1
        except Exception:   # a session that cannot send any more: the neighbours time out instead
            return
        time.sleep(linger)

    def publish_stop(self, k: int) -> None:
        """Say that this agent sends nothing after iteration k."""
        data = wire.encode(wire.Message(self.run_id, int(k), self.agent, "stop", np.zeros(0)))
        with self._cond:
            self._stop_message = data
        self._session.put(wire.stop_key(self.run_id, self.agent), data)
        self.sent += 1

    def finish(self, deadline: float) -> list[int]:
        """Say "done", then keep serving queries until every out-neighbour has said it is done
        too, or until ``deadline``; the ones not heard from."""
        data = wire.encode(wire.Message(self.run_id, 0, self.agent, "done", np.zeros(0)))
        with self._cond:
            self._done_message = data
        self._session.put(f"masilc/{self.run_id}/done/{self.agent}", data)
        next_ask = time.monotonic() + ASK_AFTER
        while True:
            with self._cond:
                left = self.receivers - self._done
                now = time.monotonic()
                if not left or now >= deadline:
                    return sorted(left)
                if now < next_ask:
                    self._cond.wait(min(next_ask, deadline) - now)
                    continue
            for i in sorted(left):
                self._get(f"masilc/{self.run_id}/done/{i}")
            next_ask = time.monotonic() + ASK_EVERY

    def _on_query(self, query) -> None:
        try:
            parts = str(query.key_expr).split("/")
            if len(parts) == 5 and parts[2] in ("shared", "all"):
                k, _, tag = parts[3].partition(".")
                if parts[2] == "all":
                    tag += ".all"
                with self._cond:
                    data = self._published_shared.get((int(k), tag)) if k.isdigit() else None
                if data is not None:
                    query.reply(wire.shared_key(self.run_id, int(k), tag, self.agent), data)
                return
            if len(parts) != 4:
                return
            with self._cond:
                if parts[2] in ("stop", "done", "fail"):
                    data = {"stop": self._stop_message, "done": self._done_message,
                            "fail": self._fail_message}[parts[2]]
                    key = f"masilc/{self.run_id}/{parts[2]}/{self.agent}"
                elif parts[2].isdigit():
                    data, key = self._published.get(int(parts[2])), wire.output_key(self.run_id, int(parts[2]), self.agent)
                else:
                    return
            if data is not None:
                query.reply(key, data)
        except Exception:   # a query that cannot be answered is left unanswered
            return

    def counts(self) -> dict:
        """Messages sent, received and ignored (by class), and queries made."""
        with self._cond:
            return {"sent": self.sent, "received": self.received, "asked": self.asked, "ignored": dict(self.ignored),
                    "shared_sent": self.shared_sent, "shared_received": self.shared_received, "fetched": self.fetched}

    def close(self) -> None:
        try:
            self._queryable.undeclare()
            self._shared_queryable.undeclare()
            if self._run_queryable is not None:
                self._run_queryable.undeclare()
            for s in self._subscribers:
                s.undeclare()
            self._session.close()
        except Exception:
            pass


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
