"""MCAP files laid out as rosbag2 writes them, and their recovery after a crash (no rclpy).

- Header profile ``ros2``; one ``ros2msg`` schema per type, its data the full ``.msg`` text
  followed by every dependency (a line of 80 ``=``, ``MSG: pkg/Type``, its text), as rosbag2
  stores it; channels with message encoding ``cdr`` and ``offered_qos_profiles`` metadata in
  the YAML form of Jazzy's rosbag2 (metadata version 9: policy names as strings, infinite
  durations as sec 9223372036, nsec 854775807); statistics and a summary at the end.
- Chunks are closed and flushed at least every ``flush_period_s``, so a process killed with
  SIGKILL leaves a file whose complete chunks :func:`recover` turns into a valid file.
"""

from __future__ import annotations

import functools
import logging
import re
import time
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

_log = logging.getLogger(__name__)

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
COMPRESSION = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
               "lz4": CompressionType.LZ4}
INFINITE = {"sec": 9223372036, "nsec": 854775807}


def _msg_path(type_name: str) -> Path:
    from ament_index_python.packages import get_package_share_directory
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    return Path(get_package_share_directory(package)) / "msg" / f"{name}.msg"


def _dependencies(package: str, text: str):
    """Non-primitive field types of a .msg text, as ``pkg/Type`` (constants are primitive)."""
    for raw in text.splitlines():
        parts = raw.split("#", 1)[0].split()
        if len(parts) < 2:
            continue
        base = re.sub(r"\[.*\]$", "", parts[0]).split("<=")[0]
        if base not in PRIMITIVES:
            yield base if "/" in base else f"{package}/{base}"


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """rosbag2's schema text for ``pkg/msg/Type``: its ``.msg`` then each dependency once."""
    def canonical(name):
        package, _, rest = name.replace("/msg/", "/").partition("/")
        return f"{package}/{rest}"

    root = canonical(type_name)
    texts, order, pending = {}, [], [root]
    while pending:
        name = pending.pop(0)
        if name in texts:
            continue
        texts[name] = _msg_path(name).read_text()
        if name != root:
            order.append(name)
        pending.extend(d for d in _dependencies(name.split("/")[0], texts[name])
                       if d not in texts)
    parts = [texts[root].rstrip("\n")]
    for name in order:
        parts.append("=" * 80 + f"\nMSG: {name}\n" + texts[name].rstrip("\n"))
    return "\n".join(parts) + "\n"


def qos_yaml(profiles) -> str:
    """``offered_qos_profiles`` for a list of plain dicts (history, depth, reliability,
    durability, liveliness as names; durations as {sec, nsec} or None for infinite)."""
    out = []
    for p in profiles:
        out.append({
            "history": p.get("history", "keep_last"), "depth": int(p.get("depth", 10)),
            "reliability": p.get("reliability", "reliable"),
            "durability": p.get("durability", "volatile"),
            "deadline": p.get("deadline") or dict(INFINITE),
            "lifespan": p.get("lifespan") or dict(INFINITE),
            "liveliness": p.get("liveliness", "automatic"),
            "liveliness_lease_duration": p.get("liveliness_lease_duration") or dict(INFINITE),
            "avoid_ros_namespace_conventions": bool(p.get("avoid_ros_namespace_conventions",
                                                          False)),
        })
    return yaml.safe_dump(out, sort_keys=False)


class McapRecordingWriter:
    """Writes CDR messages to one or more rosbag2-style MCAP files (split by size or time).

    Parameters
    ----------
    path : path-like
        The file; with splitting, files are ``<stem>_<n>.mcap`` beside it.
    compression : {"zstd", "lz4", "none"}
    chunk_size_bytes : int
        A chunk closes when this full (and at least every ``flush_period_s``).
    max_bytes, max_duration_s : int, float
        Split when the current file exceeds either (0: never).
    """

    def __init__(self, path, *, compression="zstd", chunk_size_bytes=256 * 1024,
                 flush_period_s=0.5, max_bytes=0, max_duration_s=0.0):
        if compression not in COMPRESSION:
            raise ValueError(f"compression: expected one of {sorted(COMPRESSION)} instead of "
                             f"{compression!r}")
        self.path = Path(path)
        self.split = bool(max_bytes or max_duration_s)
        self.compression, self.chunk_size_bytes = COMPRESSION[compression], chunk_size_bytes
        self.flush_period_s, self.max_bytes, self.max_duration_s = (flush_period_s, max_bytes,
                                                                    max_duration_s)
        self.files: list[Path] = []
        self.topics: dict = {}          # topic → (type, qos_yaml)
        self.message_counts: dict = {}
        self._writer = None
        self._open_next()

    def _open_next(self):
        if self._writer is not None:
            self._close_current()
        index = len(self.files)
        path = (self.path.with_name(f"{self.path.stem}_{index}{self.path.suffix or '.mcap'}")
                if self.split else self.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = path.open("wb")
        self._writer = Writer(self._stream, chunk_size=self.chunk_size_bytes,
                              compression=self.compression)
        self._writer.start(profile="ros2", library="cell_mapping_control recorder")
        self._schemas, self._channels = {}, {}
        self._opened = time.monotonic()
        self._last_flush = self._opened
        self._first_log_ns = None
        self.files.append(path)

    def add_topic(self, topic: str, type_name: str, qos: str) -> None:
        """Declare a topic (its channel is written with its first message)."""
        self.topics[topic] = (type_name, qos)

    def _channel(self, topic):
        channel_id = self._channels.get(topic)
        if channel_id is None:
            type_name, qos = self.topics[topic]
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=type_name, encoding="ros2msg",
                    data=message_definition(type_name).encode())
                self._schemas[type_name] = schema_id
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema_id,
                metadata={"offered_qos_profiles": qos})
            self._channels[topic] = channel_id
        return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns=None) -> None:
        if self._first_log_ns is None:
            self._first_log_ns = log_time_ns
        elif self.split and ((self.max_bytes and self._stream.tell() >= self.max_bytes) or (
                self.max_duration_s
                and (log_time_ns - self._first_log_ns) * 1e-9 >= self.max_duration_s)):
            self._open_next()
            self._first_log_ns = log_time_ns
        sequence = self.message_counts.get(topic, 0)
        self._writer.add_message(channel_id=self._channel(topic), log_time=log_time_ns,
                                 publish_time=publish_time_ns or log_time_ns, data=data,
                                 sequence=sequence)
        self.message_counts[topic] = sequence + 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        """Close the chunk in progress if ``flush_period_s`` has passed (bounds crash loss)."""
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period_s:
            self._writer.flush()
            self._last_flush = now

    def _close_current(self):
        self._writer.finish()
        self._stream.flush()
        self._stream.close()
        self._writer = None

    def close(self) -> None:
        if self._writer is not None:
            self._close_current()


def recover(source, destination) -> tuple[int, bool]:
    """Copy every message of a damaged MCAP file (e.g. its writer was killed) into a valid one.

    Reads records in order and stops at the first truncated or corrupted one. Returns
    (messages recovered, whether the source was complete).
    """
    schemas, channels, messages, complete = {}, {}, [], True
    with open(source, "rb") as handle:
        try:
            for record in StreamReader(handle, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
        except (McapError, EOFError, ValueError, OSError) as exc:
            complete = False
            _log.info("recover: %s ends early (%s: %s)", source, type(exc).__name__, exc)
    with open(destination, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="cell_mapping_control recover")
        schema_ids, channel_ids = {}, {}
        for message in messages:
            channel = channels.get(message.channel_id)
            if channel is None:
                continue
            if channel.id not in channel_ids:
                schema = schemas[channel.schema_id]
                if schema.id not in schema_ids:
                    schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                                   schema.data)
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[schema.id],
                    channel.metadata)
            writer.add_message(channel_ids[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()
    return len(messages), complete
