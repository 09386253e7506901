"""The node's drain (ros/drain.py): the one rclpy-private call, and the receive-order merge.

``test_taker_*`` fail loudly when rclpy changes ``Subscription.handle.take_message``, the
private API the drain relies on (rclpy's own executor uses it; there is no public take).
"""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.exceptions import InvalidHandle  # noqa: E402

from flexmanip_estimator.ros.drain import DRAIN_MAX, Drain, SeqGap, taker  # noqa: E402


@pytest.fixture
def node():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    n = rclpy.create_node("drain_test", context=ctx, start_parameter_services=False, enable_rosout=False)
    yield n
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _wait(fn, timeout: float = 10.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        got = fn()
        if got:
            return got
        time.sleep(0.01)
    return None


def test_taker_takes_one_message_and_its_rmw_info(node) -> None:
    pub = node.create_publisher(WrenchStamped, "/drain_test", 10)
    sub = node.create_subscription(WrenchStamped, "/drain_test", lambda _m: None, 10)
    take = taker(sub)  # AttributeError here: rclpy no longer has Subscription.handle.take_message
    assert take() is None, "an empty subscription must give None"
    assert _wait(lambda: pub.get_subscription_count() > 0)
    msg = WrenchStamped()
    msg.header.stamp.sec = 7
    pub.publish(msg)
    taken = _wait(take)
    assert taken is not None, "the published message was never taken"
    got, info = taken
    assert isinstance(got, WrenchStamped) and got.header.stamp.sec == 7
    # the drain orders by these two rmw info keys and counts gaps in the second
    assert info["received_timestamp"] > 0
    assert info["publication_sequence_number"] >= 1
    assert take() is None
    node.destroy_subscription(sub)
    with pytest.raises(InvalidHandle):
        take()


def test_drain_merges_by_receive_time_and_keeps_each_topic_in_order() -> None:
    handled: list[tuple[int, str]] = []
    queues = {
        0: [("p2", {"received_timestamp": 20, "publication_sequence_number": 2}),
            ("p3", {"received_timestamp": 40, "publication_sequence_number": 5})],
        1: [("w1", {"received_timestamp": 30, "publication_sequence_number": 1}),
            ("w2", {"received_timestamp": 25, "publication_sequence_number": 2})],  # receive stamps not monotonic
    }

    def make_taker(k: int):
        return lambda: queues[k].pop(0) if queues[k] else None

    drain = Drain((lambda m: handled.append((0, m)), lambda m: handled.append((1, m))))
    drain.attach([0, 1], make_taker)
    drain.callback(0)("p1", {"received_timestamp": 10, "publication_sequence_number": 1})
    assert [m for _, m in handled] == ["p1", "p2", "w1", "w2", "p3"]
    assert drain.seq[0].lost == 2 and drain.seq[1].lost == 0


def test_drain_takes_at_most_drain_max_per_subscription() -> None:
    handled: list[int] = []
    drain = Drain((handled.append,))
    drain.attach([0], lambda _s: lambda: (1, None))  # an endless backlog
    drain.pump(0, 0, None)
    assert len(handled) == 1 + DRAIN_MAX


def test_seq_gap_counts_lost_messages_and_restarts_on_a_new_publisher() -> None:
    g = SeqGap()
    for n in (1, 2, 5, 6, 1, 3):
        g.see({"publication_sequence_number": n})
    assert g.lost == 2 + 1


def test_poll_handles_everything_held_without_a_message_of_its_own() -> None:
    handled: list[str] = []
    queues = {0: [("p1", {"received_timestamp": 5, "publication_sequence_number": 1})],
              1: [("w1", {"received_timestamp": 3, "publication_sequence_number": 1})]}
    drain = Drain((handled.append, handled.append))
    drain.attach([0, 1], lambda k: lambda: queues[k].pop(0) if queues[k] else None)
    assert drain.poll() == 2
    assert handled == ["w1", "p1"]
    assert drain.poll() == 0 and handled == ["w1", "p1"]


def test_the_executor_never_runs_or_waits_on_a_drained_subscription(node) -> None:
    """Messages on a DrainedGroup subscription are not dispatched by the executor; the drain takes them."""
    from rclpy.executors import SingleThreadedExecutor

    from flexmanip_estimator.ros.drain import DrainedGroup

    called: list[int] = []
    pub = node.create_publisher(WrenchStamped, "/drain_group_test", 10)
    sub = node.create_subscription(WrenchStamped, "/drain_group_test", lambda _m: called.append(1), 10,
                                   callback_group=DrainedGroup())
    ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    assert _wait(lambda: pub.get_subscription_count() > 0)
    assert not ex.can_execute(sub)
    pub.publish(WrenchStamped())
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    assert called == []
    taken = _wait(taker(sub))
    assert taken is not None and isinstance(taken[0], WrenchStamped)
    ex.shutdown()
