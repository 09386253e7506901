"""Read a rosbag2 recording (mcap or sqlite3) for the replay, with one-line errors.

Everything that can go wrong with a bag (missing, not a bag, empty, truncated,
corrupt, missing an input topic, wrong message type) raises :class:`BagError`
whose message is one line naming the bag and the problem; the CLI prints it and
exits with 2. No ROS import here.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Message type of each role the replay reads.
ROLE_TYPES: dict[str, str] = {
    "pose": "geometry_msgs/msg/PoseStamped",
    "twist": "geometry_msgs/msg/TwistStamped",
    "markers": "geometry_msgs/msg/PoseArray",
    "input_wrench": "geometry_msgs/msg/WrenchStamped",
    "measured": "geometry_msgs/msg/WrenchStamped",
    "truth": "geometry_msgs/msg/WrenchStamped",
}
#: Roles the estimator needs; a bag without one of them cannot be replayed.
INPUT_ROLES: tuple[str, ...] = ("pose", "twist", "markers", "input_wrench")
# what a bag must have: the state filter runs without markers and uses a twist only when there is one
REQUIRED_ROLES: tuple[str, ...] = ("pose", "input_wrench")
#: The parameter that names each input role's topic.
ROLE_PARAMS: dict[str, str] = {
    "pose": "topics.body_pose",
    "twist": "topics.body_twist",
    "markers": "topics.markers",
    "input_wrench": "topics.input_wrench",
}
DEFAULT_MEASURED_TOPIC = "/flexmanip/contact_wrench/measured"
DEFAULT_TRUTH_TOPIC = "/truth/contact_wrench"


class BagError(Exception):
    """A bag cannot be replayed; the message is one line."""


def one_line(exc: BaseException) -> str:
    """``exc`` as one short line (type and message, newlines folded)."""
    text = " ".join(str(exc).split())
    name = type(exc).__name__
    return f"{name}: {text}" if text else name


@dataclass
class BagInfo:
    """What the replay needs to know about a bag before streaming it."""

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: dict[str, str]  # role -> topic present in the bag
    counts: dict[str, int]  # role -> messages declared in the metadata
    all_topics: dict[str, str] = field(default_factory=dict)  # topic -> msgtype

    @property
    def duration_s(self) -> float:
        """Duration from the first to the last message, s."""
        return max(0, self.end_ns - self.start_ns) * 1e-9


def role_topics(params: Mapping[str, Any], measured_topic: str | None = None,
                truth_topic: str | None = None) -> dict[str, str]:
    """Role -> topic name from the params (``topics.*``) and the validation topics."""
    topics = {role: str(params[name]) for role, name in ROLE_PARAMS.items()}
    topics["measured"] = measured_topic or str(params.get("topics.measured", DEFAULT_MEASURED_TOPIC))
    topics["truth"] = truth_topic or str(params.get("topics.truth", DEFAULT_TRUTH_TOPIC))
    return topics


def _storage_of(path: Path) -> str:
    if path.is_file():
        return {".mcap": "mcap", ".db3": "sqlite3"}.get(path.suffix, path.suffix)
    meta = path / "metadata.yaml"
    try:
        text = meta.read_text(encoding="utf-8")
    except OSError:
        return "?"
    for line in text.splitlines():
        if "storage_identifier" in line:
            return line.split(":", 1)[1].strip().strip("'\"")
    return "?"


class BagReader:
    """A rosbag2 bag opened with rosbags' AnyReader (typestore ROS2_JAZZY as the default).

    Use as a context manager; :meth:`info` checks the topics, :meth:`messages`
    streams ``(role, log_time_ns, msg)`` in log-time order and turns any
    read/deserialization failure into :class:`BagError`. After the stream ends
    it checks every role delivered as many messages as the metadata declares
    (a shortfall means the bag is truncated).
    """

    def __init__(self, path: str | Path, topics: Mapping[str, str]) -> None:
        self.path = Path(path)
        self.topics = dict(topics)
        self._reader: Any = None
        self.close_error: str | None = None  # why closing the bag failed (after the stream; nothing is lost)

    def __enter__(self) -> BagReader:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist")
        if self.path.is_dir() and not (self.path / "metadata.yaml").exists():
            raise BagError(f"bag {self.path} is not a rosbag2 folder (no metadata.yaml)")
        try:
            self._reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
            self._reader.open()
        except Exception as exc:  # rosbags raises many kinds on a damaged bag
            self._reader = None
            raise BagError(f"cannot read bag {self.path}: {one_line(exc)}") from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            from rosbags.highlevel import AnyReaderError

            try:
                self._reader.close()
            except (OSError, sqlite3.Error, AnyReaderError) as err:  # a damaged bag may fail to close too
                self.close_error = one_line(err)
            self._reader = None

    def info(self, required: tuple[str, ...] = REQUIRED_ROLES) -> BagInfo:
        """Check the bag: not empty, every ``required`` role present with the right type."""
        reader = self._reader
        assert reader is not None, "use BagReader as a context manager"
        try:
            connections = list(reader.connections)
            count = int(reader.message_count)
            start, end = (int(reader.start_time), int(reader.end_time)) if count else (0, 0)
        except Exception as exc:
            raise BagError(f"cannot read bag {self.path}: {one_line(exc)}") from None
        all_topics = {c.topic: c.msgtype for c in connections}
        if count == 0 or not connections:
            raise BagError(f"bag {self.path} is empty (no messages)")
        present: dict[str, str] = {}
        counts: dict[str, int] = {}
        for role, topic in self.topics.items():
            conns = [c for c in connections if c.topic == topic]
            if not conns:
                continue
            want = ROLE_TYPES[role]
            if any(c.msgtype != want for c in conns):
                raise BagError(
                    f"bag {self.path}: topic {topic} has type {conns[0].msgtype}, expected {want}")
            n = sum(int(c.msgcount) for c in conns)
            present[role] = topic
            counts[role] = n
        for role in required:
            topic = self.topics[role]
            what = ROLE_PARAMS.get(role, role)
            if role not in present:
                raise BagError(f"bag {self.path} has no input topic {topic} ({what})")
            if counts[role] == 0:
                raise BagError(f"bag {self.path}: input topic {topic} ({what}) has no messages")
        return BagInfo(self.path, _storage_of(self.path), start, end, count, present, counts, all_topics)

    def messages(self, roles: tuple[str, ...], *, stop_ns: int | None = None,
                 check_counts: bool = True) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(role, log_time_ns, message)`` in log-time order for the given roles."""
        yield from self._stream(roles, stop_ns=stop_ns, check_counts=check_counts, raw=False)

    def raw_messages(self, roles: tuple[str, ...], *, stop_ns: int | None = None,
                     check_counts: bool = True) -> Iterator[tuple[str, int, bytes]]:
        """Like :meth:`messages` but yields the CDR bytes (for playing over DDS)."""
        yield from self._stream(roles, stop_ns=stop_ns, check_counts=check_counts, raw=True)

    def deserialize(self, data: bytes, role: str) -> Any:
        """CDR bytes of ``role`` -> message (rosbags class)."""
        return self._reader.deserialize(data, ROLE_TYPES[role])

    def _stream(self, roles: tuple[str, ...], *, stop_ns: int | None, check_counts: bool,
                raw: bool) -> Iterator[tuple[str, int, Any]]:
        reader = self._reader
        assert reader is not None, "use BagReader as a context manager"
        by_topic = {self.topics[r]: r for r in roles}
        conns = [c for c in reader.connections if c.topic in by_topic]
        seen = dict.fromkeys(roles, 0)
        declared: dict[str, int] = dict.fromkeys(roles, 0)
        for c in conns:
            declared[by_topic[c.topic]] += int(c.msgcount)
        if not conns:
            return
        try:
            for conn, log_ns, data in reader.messages(connections=conns, stop=stop_ns):
                role = by_topic[conn.topic]
                msg = data if raw else reader.deserialize(data, conn.msgtype)
                seen[role] += 1
                yield role, int(log_ns), msg
        except BagError:
            raise
        except (Exception, sqlite3.Error) as exc:
            raise BagError(f"bag {self.path} is truncated or corrupt: {one_line(exc)}") from None
        if check_counts and stop_ns is None:
            for role in roles:
                if seen[role] < declared[role]:
                    raise BagError(
                        f"bag {self.path} is truncated or corrupt: topic {self.topics[role]} has {seen[role]} of "
                        f"{declared[role]} messages the metadata declares")


def estimator_calls(bag: Path, flat: Mapping[str, Any], seconds: float) -> list[tuple[str, tuple]]:
    """(kind, Estimator-call arguments) in log order for the first ``seconds`` of ``bag``, pre-converted.

    ``kind`` is pose, twist, markers or wrench (``Estimator.on_<kind>``); the topics are ``flat``'s
    ``topics.*``. For timing the estimator alone (``bench/bench_core.py``, ``validation.inertia_cost``):
    rosbags reads and deserializes, :mod:`flexmanip_estimator.io.convert` converts, once.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from flexmanip_estimator.io import convert

    kinds = {"pose": "pose", "twist": "twist", "markers": "markers", "input_wrench": "wrench"}
    roles = {flat[ROLE_PARAMS[r]]: k for r, k in kinds.items()}
    fns = {"pose": convert.pose_from_msg, "twist": convert.twist_from_msg, "markers": convert.markers_from_msg,
           "wrench": convert.wrench_from_msg}
    out: list[tuple[str, tuple]] = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic in roles]
        stop = reader.start_time + int(seconds * 1e9)
        for conn, _, data in reader.messages(connections=conns, stop=stop):
            kind = roles[conn.topic]
            out.append((kind, fns[kind](reader.deserialize(data, conn.msgtype))))
    return out
