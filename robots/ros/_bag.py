"""rosbag2 files with MCAP storage, written and read by ``rosbags`` (pure Python; no ROS installation).

A bag is a directory holding ``metadata.yaml`` (rosbag2 metadata version 8, what ``rosbags`` writes; not checked
here against an installed ``ros2 bag``, whose older releases read only older versions) and one ``.mcap`` file,
which the ``mcap`` tools and readers take on its own (a test reads it with the ``mcap`` package). Messages are
CDR-serialized with ROS 2 Humble's definitions (:func:`robots.ros.typestore`). ``/tf_static`` is offered with
transient-local durability, as tf2's static broadcaster does, so a late subscriber of a playback still receives it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from robots.ros._messages import typestore

__all__ = ["BagMessage", "BagWriter", "bag_topics", "is_bag", "read_bag"]

_NEVER = QosTime(sec=0, nsec=0)


def _qos(durability: QosDurability) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST, depth=1 if durability is QosDurability.TRANSIENT_LOCAL else 10,
        reliability=QosReliability.RELIABLE, durability=durability, deadline=_NEVER, lifespan=_NEVER,
        liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=_NEVER, avoid_ros_namespace_conventions=False,
    )  # fmt: skip


class BagWriter:
    """Write a new rosbag2 (MCAP storage) directory; a context manager (the bag is complete once it closes).

    ``write(topic, msg, stamp)`` serializes ``msg`` (a ``rosbags`` message) on ``topic`` with receive time
    ``stamp`` ns; a topic's type is fixed by its first message. ``latched`` topics (default ``/tf_static``) are
    offered transient-local.
    """

    def __init__(self, path: str | os.PathLike, *, latched: Sequence[str] = ("/tf_static",)) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"{self.path} exists; a bag is written into a new directory (choose another --out)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._latched = set(latched)
        self._connections: dict[str, Any] = {}
        self.count = 0

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def write(self, topic: str, msg: Any, stamp: int) -> None:
        msgtype = msg.__msgtype__
        conn = self._connections.get(topic)
        if conn is None:
            durability = QosDurability.TRANSIENT_LOCAL if topic in self._latched else QosDurability.VOLATILE
            conn = self._writer.add_connection(
                topic, msgtype, typestore=typestore(), offered_qos_profiles=[_qos(durability)]
            )
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise ValueError(f"topic {topic}: carries {conn.msgtype}, not {msgtype}")
        self._writer.write(conn, int(stamp), typestore().serialize_cdr(msg, msgtype))
        self.count += 1


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: its topic, type (``sensor_msgs/msg/Image``), receive time (ns) and the message."""

    topic: str
    msgtype: str
    stamp: int
    msg: Any


def is_bag(path: str | os.PathLike) -> bool:
    """True for a rosbag2 directory (it holds ``metadata.yaml``) or an ``.mcap`` file inside one."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or (p.suffix == ".mcap" and p.is_file())


def _bag_dir(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.suffix == ".mcap" and p.is_file() and (p.parent / "metadata.yaml").is_file():
        return p.parent
    if not is_bag(p) or p.is_file():
        raise ValueError(f"{p}: not a rosbag2 directory (no metadata.yaml); record one with `ros2 bag record -s mcap`")
    return p


def bag_topics(path: str | os.PathLike) -> dict[str, tuple[str, int]]:
    """Topic -> (message type, message count) of a bag."""
    with Reader(_bag_dir(path)) as r:
        return {c.topic: (c.msgtype, c.msgcount) for c in r.connections}


def _store_for(connections: Sequence[Any]) -> Typestore:
    """Our typestore, plus the types a bag defines itself (a lab's own messages, from their recorded ``.msg``
    definitions) when it has any we lack."""
    base = typestore()
    extra: dict[str, Any] = {}
    for c in connections:
        if c.msgtype not in base.types and c.msgdef and c.msgdef.data:
            extra.update(get_types_from_msg(c.msgdef.data, c.msgtype))
    if not extra:
        return base
    store = get_typestore(Stores.ROS2_HUMBLE)  # a fresh one: a bag's types must not change the shared store
    store.register(extra)
    return store


def read_bag(path: str | os.PathLike, topics: Sequence[str] | None = None) -> Iterator[BagMessage]:
    """The messages of a bag (of ``topics`` only, when given) in time order, deserialized.

    Types the bag defines itself (its recorded message definitions) are read as well as the standard ones.
    """
    # rosbags' Reader, not its AnyReader: AnyReader takes a directory named *.bag for a ROS 1 bag file.
    with Reader(_bag_dir(path)) as r:
        conns = [c for c in r.connections if topics is None or c.topic in topics]
        store = _store_for(conns)
        for conn, t, raw in r.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, int(t), store.deserialize_cdr(raw, conn.msgtype))
