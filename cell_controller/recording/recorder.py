"""recorder: writes the run's topics to an MCAP file as rosbag2 would (see mcap_io).

Subscribes with the serialized (CDR) form, so messages are stored byte for byte as sent. The
file is finalised when the node is destroyed — on SIGINT or SIGTERM (rclpy's handlers end the
spin, ``main`` destroys the node) and at the end of ``bringup``; after SIGKILL, ``recover_mcap``
rebuilds a valid file from the complete chunks (at most ``flush_period_s`` of data is lost).
"""

from __future__ import annotations

import argparse
import sys
import time

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from cell_controller.ros import common as rc
from cell_controller.recording.mcap_io import COMPRESSION, McapRecordingWriter, qos_yaml, recover
from cell_tables.errors import ConfigError


class Recorder(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.executor_kind = rc.declare_executor(self)
        known = rc.TOPIC_TYPES
        output = rc.declare(self, "output", "run.mcap", "output .mcap path", read_only=True)
        topics = rc.declare(self, "topics", list(known), "topics to record (the package's "
                            "topics; others are typed from the graph)", read_only=True)
        compression = rc.declare(self, "compression", "zstd",
                                 f"chunk compression: {sorted(COMPRESSION)}", read_only=True)
        if compression not in COMPRESSION:
            raise ConfigError(f"compression: expected one of {sorted(COMPRESSION)} instead of "
                              f"{compression!r}")
        self.writer = McapRecordingWriter(
            output, compression=compression,
            chunk_size_bytes=rc.declare(self, "chunk_size_bytes", 256 * 1024,
                                        "chunk size (bytes)", read_only=True,
                                        range_=(1024, 1 << 30)),
            flush_period_s=rc.declare(self, "flush_period_s", 0.5,
                                      "close and flush a chunk at least this often (s): the "
                                      "most a SIGKILL can lose", read_only=True,
                                      range_=(0.01, 3600.0)),
            max_bytes=rc.declare(self, "max_bytes", 0, "split at this file size (0: never)",
                                 read_only=True, range_=(0, 1 << 62)),
            max_duration_s=rc.declare(self, "max_duration_s", 0.0,
                                      "split after this long (0: never)", read_only=True,
                                      range_=(0.0, 1e9)))
        self._wait_for = _publisher_counts(self, self.declare_parameter(
            "wait_for_publishers", Parameter.Type.STRING_ARRAY, ParameterDescriptor(
                description="lockstep across processes: 'topic=count' entries; the plant's "
                "topics (/joint_states, /clock) are subscribed only once each of these has "
                "that many publishers matched, so that a plant waiting for its state "
                "listeners (wait_for_subscribers) starts when this recorder hears everyone",
                read_only=True)).value or [])
        self.counts = {self.resolve_topic_name(topic): 0 for topic in topics}
        self._qos_known = set()      # topics whose publishers' offered QoS has been looked up
        self._pending = {}
        self._recorded_subs = {}     # resolved topic → its subscription
        # The plant's topics last: see wait_for_publishers. Participants that missed each
        # other's discovery announcement under load meet only at the next one, seconds later
        # (a CI run lost the first ~100 fine-motion messages of a lockstep run that way).
        gated = {self.resolve_topic_name(t) for t in (rc.JOINT_STATES, rc.CLOCK)
                 } if self._wait_for else set()
        self._gated = []             # requested plant topics, subscribed once everyone is heard
        for topic in topics:
            if self.resolve_topic_name(topic) in gated:
                self._gated.append(topic)
            elif topic in known:
                type_name, qos = known[topic]
                self._subscribe(topic, type_name, qos)
            else:
                self._pending[topic] = None
        missing = sorted(set(self._wait_for) - set(self._recorded_subs))
        if missing:
            raise ConfigError(f"wait_for_publishers: expected recorded topics of the package "
                              f"other than the plant's, {sorted(self._recorded_subs)}, instead "
                              f"of {missing}")
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._poll, clock=steady)
        self.get_logger().info(f"recording {len(topics)} topics to {output}")

    def _subscribe(self, topic, type_name, qos: QoSProfile):
        # Channels carry the fully resolved name (namespace and remaps applied), as rosbag2's.
        topic = self.resolve_topic_name(topic)
        msg_type = rc.message_class(type_name)
        self.writer.add_topic(topic, type_name, qos_yaml([rc.qos_to_dict(qos)]))
        # Depth well above any burst: a reliable subscription that keeps everything queued.
        deep = rc.deep_history(qos)
        if self.executor_kind == "events":
            # rclpy's EventsExecutor takes no message-info callbacks: the time of the callback.
            def callback(data, t=topic):
                self._on_message(t, data, None)
        else:
            def callback(data, info, t=topic):
                self._on_message(t, data, info)
        self._recorded_subs[topic] = self.create_subscription(msg_type, topic, callback, deep,
                                                              raw=True)

    def _poll(self):
        if self._gated and all(self._recorded_subs[t].get_publisher_count() >= n
                               for t, n in self._wait_for.items()):
            for topic in self._gated:
                self._subscribe(topic, *rc.TOPIC_TYPES[topic])
            self._gated = []
        # Types of requested topics outside the package's, once they appear in the graph.
        if self._pending:
            graph = dict(self.get_topic_names_and_types())
            for topic in list(self._pending):
                if self.resolve_topic_name(topic) in graph:
                    infos = self.get_publishers_info_by_topic(topic)
                    # As rosbag2: reliable only if every publisher offers it.
                    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                                   for i in infos)
                    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE
                                     if reliable else ReliabilityPolicy.BEST_EFFORT)
                    self._subscribe(topic, graph[self.resolve_topic_name(topic)][0], qos)
                    del self._pending[topic]
        self.writer.maybe_flush()

    def _on_message(self, topic, data: bytes, info):
        if topic not in self._qos_known:
            # The channel is written with its first message: record the QoS its publishers
            # really offer (as rosbag2 does), not the subscription's, before that.
            self._qos_known.add(topic)
            infos = self.get_publishers_info_by_topic(topic)
            if infos:
                type_name, _ = self.writer.topics[topic]
                self.writer.add_topic(topic, type_name,
                                      qos_yaml([rc.qos_to_dict(i.qos_profile) for i in infos]))
        # As rosbag2 (since Jazzy): the middleware's receive time is the log time and its
        # send time the publish time. The callback's own time is not causal across topics: a
        # starved recorder woken with a state and the command it caused both waiting takes
        # them in subscription order.
        received_ns = (info or {}).get("received_timestamp") or time.time_ns()
        self.writer.write(topic, data, received_ns, (info or {}).get("source_timestamp"))
        self.counts[topic] += 1

    def destroy_node(self):
        self.writer.close()
        return super().destroy_node()


def _publisher_counts(node, entries) -> dict:
    """``['topic=count', …]`` → {resolved topic: count}; ConfigError on anything else."""
    counts = {}
    for entry in entries:
        topic, _, count = entry.partition("=")
        if not topic or not count.isdigit():
            raise ConfigError(f"wait_for_publishers: expected 'topic=count' entries instead of "
                              f"{entry!r}")
        counts[node.resolve_topic_name(topic)] = int(count)
    return counts


def main(args=None):
    return rc.run_node(Recorder, args, usage=rc.node_usage('recorder', Recorder))


def recover_main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="recover_mcap",
                                     description="rebuild a valid MCAP file from a damaged one "
                                                 "(e.g. its recorder was killed)")
    parser.add_argument("source")
    parser.add_argument("destination")
    args = parser.parse_args(argv)
    count, complete = recover(args.source, args.destination)
    print(f"{count} messages recovered into {args.destination}"
          + ("" if complete else f" ({args.source} was truncated or damaged)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
