"""ROS 2 on the wire through Cyclone DDS: names, QoS, remapping, a loopback configuration.

A ROS 2 node is a DDS participant; the ROS topic ``/cmd_vel`` is the DDS topic ``rt/cmd_vel``
(:func:`epihome.ros.msgs.topic_name`) and a message type is the DDS type
``pkg::msg::dds_::Name_`` with CDR payloads. :class:`RosPeer` is one participant with the QoS
profiles ROS 2 users expect:

- :data:`SENSOR_DATA` (camera images): best effort, keep last 5, volatile
  (``rclcpp::SensorDataQoS``);
- :data:`RELIABLE` (``cmd_vel``, status, pose): reliable, keep last 10, volatile (the
  ``rclcpp`` default).

Topic names are remapped ROS-style (``--remap /camera/image_raw:=/front/image_raw``) by
:class:`Remaps`. On one machine without a network, :func:`loopback_xml` restricts Cyclone to
``lo`` (no multicast, peer 127.0.0.1); set it (or a file with it) as ``CYCLONEDDS_URI`` before
the first participant is created.
"""

from __future__ import annotations

import os
import re
import threading
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from epihome.closing import Closing
from epihome.errors import InvalidParameterError

#: ROS 2 domain ids that map to valid RTPS ports with the default port mapping.
DOMAIN_ID_MAX = 232

_NAME = re.compile(r"^/[A-Za-z_~][A-Za-z0-9_/]*$")


def loopback_xml(max_participants: int = 30) -> str:
    """A Cyclone DDS configuration for one machine: loopback only, unicast discovery, and
    large UDP fragments (a 640 x 480 image is 15 datagrams instead of about 700)."""
    return (
        '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast><MaxMessageSize>65500B</MaxMessageSize>"
        "<FragmentSize>62000B</FragmentSize></General>"
        '<Internal><SocketReceiveBufferSize min="8MB"/></Internal><Discovery><Peers>'
        '<Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>'
        f"<MaxAutoParticipantIndex>{int(max_participants)}</MaxAutoParticipantIndex>"
        "</Discovery></Domain></CycloneDDS>"
    )


def check_domain_id(domain_id: Any) -> int:
    """The ROS 2 domain id as an int in 0-232, or InvalidParameterError naming it."""
    if isinstance(domain_id, bool) or not isinstance(domain_id, int):
        try:
            domain_id = int(str(domain_id))
        except ValueError:
            raise InvalidParameterError(
                f"domain id must be an integer in 0-{DOMAIN_ID_MAX}, got {domain_id!r}"
            ) from None
    if not 0 <= domain_id <= DOMAIN_ID_MAX:
        raise InvalidParameterError(
            f"domain id must be in 0-{DOMAIN_ID_MAX} (ROS_DOMAIN_ID), got {domain_id}"
        )
    return domain_id


def default_domain_id() -> int:
    """``ROS_DOMAIN_ID`` from the environment, else 0 (as ROS 2)."""
    value = os.environ.get("ROS_DOMAIN_ID", "").strip()
    return check_domain_id(value) if value else 0


def check_topic(name: str) -> str:
    """A fully qualified ROS 2 topic name (``/a/b_c``), or InvalidParameterError."""
    if not isinstance(name, str) or not _NAME.match(name) or "//" in name or name.endswith("/"):
        raise InvalidParameterError(
            f"topic {name!r} is not a fully qualified ROS 2 name: use /letters_digits/like_this"
        )
    return name


class Remaps:
    """ROS-style topic remapping: ``Remaps(["/camera/image_raw:=/front/image"])``."""

    def __init__(self, rules: Iterable[str] = ()) -> None:
        self.rules: dict[str, str] = {}
        for rule in rules:
            if not isinstance(rule, str) or rule.count(":=") != 1:
                raise InvalidParameterError(
                    f"remap {rule!r} must be FROM:=TO, e.g. /cmd_vel:=/base/cmd_vel"
                )
            src, dst = (s.strip() for s in rule.split(":="))
            self.rules[check_topic(src)] = check_topic(dst)

    def __call__(self, name: str) -> str:
        return self.rules.get(name, name)

    def __repr__(self) -> str:
        return f"Remaps({[f'{a}:={b}' for a, b in self.rules.items()]})"


def _qos() -> tuple[Any, Any]:
    from cyclonedds.core import Policy
    from cyclonedds.qos import Qos
    from cyclonedds.util import duration

    sensor = Qos(
        Policy.Reliability.BestEffort,
        Policy.History.KeepLast(5),
        Policy.Durability.Volatile,
    )
    reliable = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(10),
        Policy.Durability.Volatile,
    )
    return sensor, reliable


def _latched_qos() -> Any:
    """Reliable, transient local, keep last 1: a late joiner gets the last sample."""
    from cyclonedds.core import Policy
    from cyclonedds.qos import Qos
    from cyclonedds.util import duration

    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
    )


def _delete_now(participant: Any, owned: list[Any]) -> None:
    """``dds_delete`` the participant (Cyclone deletes its children with it) and unregister
    the Python objects of ``owned`` from cyclonedds' handle map, so that their finalizers,
    whenever the collector runs them, have nothing left to delete."""
    from cyclonedds.core import Entity

    registry = Entity._entities  # handle -> entity; Entity.__del__ deletes only what is in it
    for entity in owned:
        registry.pop(entity._ref, None)
    participant._delete(participant._ref)


class RosPeer(Closing):
    """One DDS participant speaking ROS 2: typed writers and readers by ROS topic name.

    ``subscribe`` calls ``callback(sample)`` on Cyclone's listener thread for every sample:
    keep the callback short (hand work to another thread). ``close`` deletes the participant
    (every writer and reader with it).
    """

    def __init__(self, domain_id: int | None = None, remaps: Remaps | None = None) -> None:
        from cyclonedds.domain import DomainParticipant

        self.domain_id = default_domain_id() if domain_id is None else check_domain_id(domain_id)
        self.remaps = remaps or Remaps()
        self.sensor_qos, self.reliable_qos = _qos()
        self._dp = DomainParticipant(self.domain_id)
        self._entities: list[Any] = []
        self.errors: deque[str] = deque(maxlen=100)  # callback failures, newest last
        self._lock = threading.Lock()
        self._closed = False
        self._readers: list[Any] = []  # the node's own, for ros_discovery_info
        self._writers: list[Any] = []
        self._node: tuple[str, str] | None = None  # (namespace, name) once announced
        self._discovery: Any = None

    def _topic(self, name: str, msg_type: type) -> Any:
        from cyclonedds.topic import Topic

        from epihome.ros.msgs import topic_name

        topic = Topic(self._dp, topic_name(self.remaps(check_topic(name))), msg_type)
        self._entities.append(topic)
        return topic

    def publisher(
        self, name: str, msg_type: type, sensor: bool = False, latched: bool = False
    ) -> Any:
        """A DataWriter for the ROS topic ``name`` (remapped) with the reliable or the
        sensor-data QoS; ``latched``: reliable, transient local, keep last 1 (a late joiner
        gets the last sample, as a ROS 2 action's status topic)."""
        from cyclonedds.pub import DataWriter

        qos = self.sensor_qos if sensor else self.reliable_qos
        if latched:
            qos = _latched_qos()
        writer = DataWriter(self._dp, self._topic(name, msg_type), qos=qos)
        self._entities.append(writer)
        self._writers.append(writer)
        self._reannounce()
        return writer

    def subscribe(
        self, name: str, msg_type: type, callback: Callable[[Any], None], sensor: bool = False
    ) -> Any:
        """A DataReader for the ROS topic ``name`` (remapped) calling ``callback(sample)``."""
        from cyclonedds.core import Listener
        from cyclonedds.sub import DataReader, InvalidSample

        def on_data(reader: Any) -> None:
            # runs on Cyclone's thread: an exception here would only be printed by ctypes
            try:
                samples = reader.take(N=64)
            except Exception as exc:  # noqa: BLE001 (a malformed sample must not kill us)
                self.errors.append(f"{name}: {type(exc).__name__}: {exc}")
                return
            for sample in samples:
                if self._closed or isinstance(sample, InvalidSample):
                    continue  # a writer's dispose/unregister notice carries no data
                try:
                    callback(sample)
                except Exception as exc:  # noqa: BLE001
                    self.errors.append(f"{name}: {type(exc).__name__}: {exc}")

        qos = self.sensor_qos if sensor else self.reliable_qos
        reader = DataReader(
            self._dp, self._topic(name, msg_type), qos=qos,
            listener=Listener(on_data_available=on_data),
        )  # fmt: skip
        self._entities.append(reader)
        self._readers.append(reader)
        self._reannounce()
        return reader

    # ------------------------------------------------------------------ the ROS 2 graph
    def announce(self, node_name: str, namespace: str = "/") -> Any:
        """Say on ``ros_discovery_info`` that this participant holds the node ``namespace`` /
        ``node_name`` with its readers and writers, as rmw does, so that ``ros2 node list``
        shows it (``rmw_dds_common/msg/ParticipantEntitiesInfo``: the GUIDs as gids; reliable,
        transient local, keep last 1, so a late joiner gets it). Readers and writers made later
        are announced as they come. Returns the message sent."""
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        from epihome.ros.msgs import DISCOVERY_TOPIC, ParticipantEntitiesInfo

        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", node_name or ""):
            raise InvalidParameterError(
                f"node name {node_name!r}: letters, digits and '_', starting with a letter"
            )
        if self._discovery is None:
            topic = Topic(self._dp, DISCOVERY_TOPIC, ParticipantEntitiesInfo)
            self._discovery = DataWriter(self._dp, topic, qos=_latched_qos())
            self._entities += [topic, self._discovery]
        self._node = (namespace, node_name)
        return self._reannounce()

    def entities_info(self) -> Any:
        """This participant's ``ParticipantEntitiesInfo`` (its node, once announced)."""
        from epihome.ros.msgs import NodeEntitiesInfo, ParticipantEntitiesInfo, gid

        nodes = []
        if self._node is not None:
            nodes.append(NodeEntitiesInfo(
                node_namespace=self._node[0], node_name=self._node[1],
                reader_gid_seq=[gid(r.guid) for r in self._readers],
                writer_gid_seq=[gid(w.guid) for w in self._writers],
            ))  # fmt: skip
        return ParticipantEntitiesInfo(gid=gid(self._dp.guid), node_entities_info_seq=nodes)

    def _reannounce(self) -> Any:
        if self._discovery is None or self._closed:
            return None
        info = self.entities_info()
        self._discovery.write(info)
        return info

    def close(self) -> None:
        """Delete the participant and every writer, reader and topic of it, now, in the
        calling thread (never call it from a subscription callback).

        Deletion is not left to the garbage collector: a reader's listener holds its callback,
        which usually holds its owner, so the entities sit in reference cycles that the cyclic
        collector frees in whichever thread next allocates. That may be a thread inside a
        ``write`` delivering to a reader of this process; deleting a writer there waits
        forever for that same thread (seen in the suite: a node's status write hung in
        ``dds_writer_close``).
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        dp, self._dp = self._dp, None
        owned, self._entities = [*self._entities, dp], []
        _delete_now(dp, owned)


__all__ = [
    "DOMAIN_ID_MAX",
    "Remaps",
    "RosPeer",
    "check_domain_id",
    "check_topic",
    "default_domain_id",
    "loopback_xml",
]
