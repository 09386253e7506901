"""Drain and order the node's inputs: per executor wake-up, take what every subscription holds.

rclpy's executor costs several times an estimate per callback (wait set, task, coroutine), so
one callback per message keeps up with fewer messages per second than the F/T sensor sends
(docs/benchmark.md has the numbers). Each subscription callback therefore also takes what the
four subscriptions already hold (at most :data:`DRAIN_MAX` each) and hands the batch to the
handlers merged by the time the messages reached this process (rmw ``received_timestamp``):
the log-time order in which a bag recorded here would replay them, instead of one topic's
backlog after another (which runs the wrench stream ahead of the pose when the node is
behind and makes every sample ``stale_pose``).

The one use of rclpy-private API in the package is :func:`taker`; ``test_ros_drain.py`` fails
loudly when rclpy changes it.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.subscription import Subscription

#: Messages taken per subscription per executor wake-up at most.
DRAIN_MAX = 64

Taken = tuple[Any, Mapping[str, Any]]


def taker(sub: Subscription) -> Callable[[], Taken | None]:
    """A function that takes one already received message of ``sub`` (``(msg, info)``) or returns None.

    rclpy-PRIVATE API: ``Subscription.handle.take_message(msg_type, raw)`` is what rclpy's own
    executor calls (``Executor._take_subscription``); rclpy has no public non-blocking take.
    The attributes are looked up here, once, so that a changed rclpy fails at node start-up,
    not in the hot path. Raises InvalidHandle once the subscription is destroyed.
    """
    handle = sub.handle
    take_message = handle.take_message
    msg_type, raw = sub.msg_type, sub.raw

    def take() -> Taken | None:
        with handle:
            return take_message(msg_type, raw)

    return take


class DrainedGroup(CallbackGroup):
    """A callback group the executor never waits on or runs: the drain takes its subscriptions' messages.

    rclpy's executor leaves entities whose group says they cannot execute out of its wait set
    (``Executor.can_execute``), so a message on them costs no executor wake-up (a wait-set rebuild
    over every entity of the node); the next wake-up of another input (the F/T wrench) or of the
    node's poll timer takes them with :class:`Drain`. The mocap inputs go here: the estimator needs
    them only at the next F/T stamp.
    """

    def can_execute(self, entity: Any) -> bool:
        """Never: the drain takes these messages."""
        return False

    def beginning_execution(self, entity: Any) -> bool:
        """Never starts (the executor does not get here, as can_execute is False)."""
        return False

    def ending_execution(self, entity: Any) -> None:
        """Nothing to release."""


def received_ns(info: Mapping[str, Any] | None) -> int:
    """Receive time (rmw message info) of a message, ns; 0 if the rmw does not provide it."""
    if not info:
        return 0
    return info.get("received_timestamp") or 0


class SeqGap:
    """Messages lost in transport, from gaps in the publisher's sequence numbers.

    Assumes one publisher per topic (the rmw info carries no publisher id here): a sequence
    number that goes back is taken as a new publisher and starts a new count.
    """

    __slots__ = ("last", "lost")

    def __init__(self) -> None:
        self.last = 0
        self.lost = 0

    def see(self, info: Mapping[str, Any] | None) -> None:
        """Account for one message's rmw info."""
        n = info.get("publication_sequence_number") if info else None
        if not n:
            return
        if self.last and n > self.last + 1:
            self.lost += n - self.last - 1
        self.last = n


def _order(item: tuple[int, int, Any]) -> int:
    return item[0]


class Drain:
    """The callback of every input subscription: this message plus all already received, in arrival order.

    ``handlers[k]`` handles a message of the k-th subscription (:meth:`attach`); on equal receive
    stamps the lower k goes first (the node lists the mocap before the wrench that needs it).
    """

    def __init__(self, handlers: Sequence[Callable[[Any], None]]) -> None:
        self._handlers = tuple(handlers)
        self._takers: list[Callable[[], Taken | None]] = []
        self.seq = [SeqGap() for _ in self._handlers]
        self.destroyed = 0  # takes refused because a subscription was already destroyed (shutdown)

    def callback(self, kind: int) -> Callable[[Any, Any], None]:
        """The subscription callback for input ``kind`` (two arguments: rclpy then passes the message info)."""
        def callback(msg: Any, info: Any) -> None:
            self.pump(kind, msg, info)

        return callback

    def attach(self, subs: Sequence[Any], make_taker: Callable[[Any], Callable[[], Taken | None]] = taker) -> None:
        """The subscriptions to drain, ``subs[k]`` delivering the messages of ``handlers[k]``.

        ``make_taker``: :func:`taker` (a test passes a stand-in).
        """
        if len(subs) != len(self._handlers):
            raise ValueError(f"{len(subs)} subscriptions for {len(self._handlers)} handlers")
        self._takers = [make_taker(sub) for sub in subs]

    def poll(self) -> int:
        """Handle everything the subscriptions hold (the poll timer: inputs that do not wake the executor)."""
        return self.pump(-1, None)

    def pump(self, kind: int, msg: Any, info: Mapping[str, Any] | None = None) -> int:
        """Handle ``msg`` of input ``kind`` and everything the subscriptions already hold, merged by receive time.

        ``kind < 0``: no message of its own (the poll). Returns how many messages were handled.
        """
        seq = self.seq
        runs: list[list[tuple[int, int, Any]]] = [[] for _ in self._handlers]
        n = 0
        if kind >= 0:
            seq[kind].see(info)
            runs[kind].append((received_ns(info), kind, msg))
            n = 1
        try:
            for k, take in enumerate(self._takers):
                gap = seq[k]
                run = runs[k]
                for _ in range(DRAIN_MAX):
                    taken = take()
                    if taken is None:
                        break
                    gap.see(taken[1])
                    run.append((received_ns(taken[1]), k, taken[0]))
                    n += 1
        except InvalidHandle:  # a subscription destroyed during shutdown: handle what we have
            self.destroyed += 1
        handlers = self._handlers
        if n == 1 and kind >= 0:
            handlers[kind](msg)
            return 1
        # k-way merge by receive time: never reorders messages of one topic (a sort did: the rmw's
        # receive stamps are not monotonic in take order, and every swap cost a sample as out_of_order)
        for _, k, m in heapq.merge(*runs, key=_order):
            handlers[k](m)
        return n
