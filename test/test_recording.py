"""Recording to MCAP, recovery, replay, re-simulation and analysis, with real files."""

import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter

from conftest import REPO, ros_process_env

pytestmark = pytest.mark.ros


def _read_mcap(path):
    """(summary, [(topic, decoded)]) with the mcap reader and its ROS 2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        messages = [(c.topic, d) for _, c, _, d in reader.iter_decoded_messages()]
    return header, summary, messages


def _read_rosbags(path):
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    with AnyReader([Path(path)]) as reader:
        return [(c.topic, reader.deserialize(raw, c.msgtype))
                for c, _, raw in reader.messages()]


def test_round_trip_every_message_through_two_independent_readers(harness, ros_context,
                                                                  tmp_path):
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    from cell_controller.ros import common as rc
    from cell_controller.recording.recorder import Recorder

    path = tmp_path / "round.mcap"
    recorder = harness.add(Recorder(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(path))]))
    probe = harness.probe
    pubs = {rc.JOINT_STATES: probe.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS),
            rc.EFFORT_COMMANDS: probe.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                                       rc.STREAM_QOS),
            rc.DIAGNOSTICS: probe.create_publisher(DiagnosticArray, rc.DIAGNOSTICS,
                                                   rc.STREAM_QOS),
            rc.CONTROLLER_STATUS: probe.create_publisher(String, rc.CONTROLLER_STATUS,
                                                         rc.EVENT_QOS),
            rc.CLOCK: probe.create_publisher(Clock, rc.CLOCK, rc.STREAM_QOS)}
    harness.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()))
    n = 120
    for k in range(n):
        stamp = rc.ns_to_stamp(k * 10_000_000, Time)
        js = JointState(name=["pendulum_joint"], position=[0.01 * k], velocity=[-0.5 * k],
                        effort=[15.0 if k % 2 else -15.0])
        js.header.stamp = stamp
        pubs[rc.JOINT_STATES].publish(js)
        pubs[rc.EFFORT_COMMANDS].publish(Float64MultiArray(data=[float(k)]))
        diag = DiagnosticArray(status=[DiagnosticStatus(
            level=DiagnosticStatus.WARN, name="cell_controller", message=f"m{k}",
            values=[KeyValue(key="k", value=str(k))])])
        diag.header.stamp = stamp
        pubs[rc.DIAGNOSTICS].publish(diag)
        pubs[rc.CONTROLLER_STATUS].publish(String(data=f'{{"k": {k}}}'))
        pubs[rc.CLOCK].publish(Clock(clock=stamp))
        harness.spin_for(0.002)
    # The recorder names channels fully resolved, as rosbag2 does.
    published = {recorder.resolve_topic_name(topic): n for topic in pubs}
    assert harness.spin_until(lambda: all(recorder.counts[t] == n for t in published), 10)
    harness.remove(recorder)                      # finalises the file

    header, summary, messages = _read_mcap(path)
    assert header.profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    state_schema = next(s for s in summary.schemas.values()
                        if s.name == "sensor_msgs/msg/JointState")
    assert b"=" * 80 + b"\nMSG: std_msgs/Header" in state_schema.data
    for channel in summary.channels.values():
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert qos and qos[0]["reliability"] == "reliable" and "deadline" in qos[0]
    assert summary.statistics.message_count == sum(published.values())
    counts = {}
    for topic, _ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == published
    states = [m for t, m in messages if t == "/" + rc.JOINT_STATES]
    assert [s.position[0] for s in states] == [0.01 * k for k in range(n)]
    diags = [m for t, m in messages if t == "/" + rc.DIAGNOSTICS]
    assert all(d.status[0].level in (1, b"\x01") for d in diags)

    second = _read_rosbags(path)                  # an independent reader, same content
    assert len(second) == len(messages)
    assert [m.position[0] for t, m in second if t == "/" + rc.JOINT_STATES] == \
        [s.position[0] for s in states]
    assert [m.status[0].message for t, m in second if t == "/" + rc.DIAGNOSTICS] == \
        [f"m{k}" for k in range(n)]


def test_recorder_listens_to_the_plant_only_once_it_hears_every_publisher(harness, ros_context,
                                                                          tmp_path):
    """wait_for_publishers: the recorder's /joint_states and /clock subscriptions appear only
    once two command publishers and a status publisher are matched, so a lockstep plant that
    waits for its state listeners cannot start before the recorder hears everyone. A
    malformed entry, or a topic it does not record, is refused."""
    from std_msgs.msg import Float64MultiArray, String

    from cell_controller.ros import common as rc
    from cell_controller.recording.recorder import Recorder
    from cell_tables.errors import ConfigError

    waits = [f"{rc.EFFORT_COMMANDS}=2", f"{rc.FINE_STATUS}=1"]
    harness.add(Recorder(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(tmp_path / "gated.mcap")),
        Parameter("wait_for_publishers", value=waits)]))
    probe = harness.probe

    def plant_listeners():
        return (probe.count_subscribers(rc.JOINT_STATES),
                probe.count_subscribers(rc.CLOCK))

    first = probe.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS, rc.STREAM_QOS)
    status = probe.create_publisher(String, rc.FINE_STATUS, rc.EVENT_QOS)
    assert harness.spin_until(lambda: first.get_subscription_count() >= 2)   # probe + recorder
    harness.spin_for(1.0)                       # five of the recorder's polls: still gated
    assert plant_listeners() == (0, 0)
    second = probe.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS, rc.STREAM_QOS)
    assert harness.spin_until(lambda: plant_listeners() == (1, 1), 5.0)
    del first, second, status

    for entry, reason in (("effort_controller/commands", "'topic=count'"),
                          ("joint_states=1", "instead of ['/joint_states']")):
        with pytest.raises(ConfigError, match=re.escape(reason)):
            Recorder(context=ros_context, parameter_overrides=[
                Parameter("output", value=str(tmp_path / "refused.mcap")),
                Parameter("wait_for_publishers", value=[entry])])


def _cdr_joint_state(k):
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from cell_controller.ros import common as rc
    msg = JointState(name=["pendulum_joint"], position=[float(k)], velocity=[0.0])
    msg.header.stamp = rc.ns_to_stamp(k * 20_000_000, Time)
    return serialize_message(msg)


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_split_by_size_and_compression(tmp_path, compression):
    from cell_controller.recording.mcap_io import McapRecordingWriter, qos_yaml

    writer = McapRecordingWriter(tmp_path / "split.mcap", compression=compression,
                                 chunk_size_bytes=4096, max_bytes=20_000)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState", qos_yaml([{}]))
    for k in range(1500):
        writer.write("/joint_states", _cdr_joint_state(k), 1_000_000 * k)
    writer.close()
    assert len(writer.files) > 2 and all(p.name.startswith("split_") for p in writer.files)
    positions = []
    for path in writer.files:
        _, summary, messages = _read_mcap(path)
        assert summary.statistics.message_count == len(messages)
        positions += [m.position[0] for _, m in messages]
    assert positions == [float(k) for k in range(1500)]


PUBLISHER = textwrap.dedent("""
    import sys, time
    import rclpy
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from cell_controller.ros import common as rc
    n, pause_s = int(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("publisher")
    pub = node.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS)
    while pub.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    for k in range(n):
        msg = JointState(name=["j"], position=[float(k)], velocity=[0.0])
        msg.header.stamp = rc.ns_to_stamp(k * 10_000_000, Time)
        pub.publish(msg)
        time.sleep(0.005)
    print("published", n, flush=True)
    time.sleep(pause_s)
    node.destroy_node()
    rclpy.try_shutdown()
""")


def _record_subprocess(tmp_path, n, pause_s, **params):
    env = ros_process_env()
    path = tmp_path / "sig.mcap"
    args = [sys.executable, "-m", "cell_controller.recording.recorder", "--ros-args", "-p",
            f"output:={path}", "-p", "topics:=['/joint_states']"]
    for key, value in params.items():
        args += ["-p", f"{key}:={value}"]
    recorder = subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT)
    publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(n), str(pause_s)],
                                 cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    line = publisher.stdout.readline()
    assert line.startswith("published"), line
    return path, recorder, publisher


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_finalise_the_file(tmp_path, sig):
    path, recorder, publisher = _record_subprocess(tmp_path, 200, 3.0)
    time.sleep(1.0)                      # the last messages arrive
    recorder.send_signal(sig)
    assert recorder.wait(timeout=20) == 0, recorder.stdout.read()
    publisher.kill()
    publisher.wait()
    _, summary, messages = _read_mcap(path)
    assert summary.statistics.message_count == len(messages) == 200
    assert [m.position[0] for _, m in messages] == [float(k) for k in range(200)]


def test_sigkill_leaves_a_file_whose_messages_can_be_recovered(tmp_path):
    from cell_controller.recording.mcap_io import recover

    path, recorder, publisher = _record_subprocess(tmp_path, 150, 3.0, flush_period_s=0.2)
    time.sleep(1.0)                      # > flush_period_s since the last message
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(timeout=20)
    publisher.kill()
    publisher.wait()
    fixed = tmp_path / "recovered.mcap"
    count, complete = recover(path, fixed)
    assert not complete                  # no summary, no footer: killed mid-file
    assert count == 150
    _, summary, messages = _read_mcap(fixed)
    assert [m.position[0] for _, m in messages] == [float(k) for k in range(150)]

    from cell_controller.recording.recorder import recover_main
    assert recover_main([str(path), str(tmp_path / "again.mcap")]) == 0
    assert len(_read_mcap(tmp_path / "again.mcap")[2]) == 150


def test_replay_keeps_the_recorded_timing_and_selects_topics(harness, ros_context, tmp_path):
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from cell_controller.ros import common as rc
    from cell_controller.recording.mcap_io import McapRecordingWriter, qos_yaml
    from cell_controller.recording.replay import Player

    path = tmp_path / "timed.mcap"
    writer = McapRecordingWriter(path)
    writer.add_topic(rc.JOINT_STATES, "sensor_msgs/msg/JointState", qos_yaml([{}]))
    writer.add_topic(rc.CONTROLLER_STATUS, "std_msgs/msg/String",
                     qos_yaml([{"durability": "transient_local", "depth": 20}]))
    spacing_ns = 20_000_000
    for k in range(30):
        writer.write(rc.JOINT_STATES, _cdr_joint_state(k), 10**12 + k * spacing_ns)
        writer.write(rc.CONTROLLER_STATUS, serialize_message(String(data=str(k))),
                     10**12 + k * spacing_ns)
    writer.close()

    arrivals, statuses, clocks = [], [], []
    harness.probe.create_subscription(JointState, rc.JOINT_STATES,
                                      lambda m: arrivals.append((time.monotonic(),
                                                                 m.position[0])), rc.STREAM_QOS)
    harness.probe.create_subscription(String, rc.CONTROLLER_STATUS, statuses.append,
                                      rc.EVENT_QOS)
    harness.probe.create_subscription(Clock, rc.CLOCK, clocks.append, rc.STREAM_QOS)
    player = harness.add(Player(path, rate=2.0, topics=[rc.JOINT_STATES], clock=True,
                                context=ros_context))
    assert harness.spin_until(lambda: player.done and len(arrivals) == 30, 10)
    assert [a[1] for a in arrivals] == [float(k) for k in range(30)]
    gaps = np.diff([a[0] for a in arrivals])
    assert np.median(gaps) == pytest.approx(spacing_ns * 1e-9 / 2, abs=0.004)
    # The span: never shorter than the recording's at rate 2 (less the first arrival's own
    # delay); longer only by a stall of this process's executor, which under a loaded
    # two-worker run delayed the last arrival by 0.11 s (the median gap is the rate check).
    span_s = arrivals[-1][0] - arrivals[0][0]
    assert 29 * 0.01 - 0.04 <= span_s <= 29 * 0.01 + 0.2, span_s
    assert statuses == []                                  # not selected
    assert harness.spin_until(lambda: len(clocks) >= 30)
    assert clocks[0].clock.sec == 1000                     # the recording's time
    looped = harness.add(Player(path, rate=20.0, loop=True, context=ros_context))
    before = len(arrivals)
    assert harness.spin_until(lambda: len(arrivals) > before + 60, 10)
    assert not looped.done


def test_recorded_default_run_counts_resimulation_and_analysis(ros_context, default_tables,
                                                                tmp_path):
    """The default task set through the real nodes, recorded: every task arrives, nothing is
    lost, the controller's decisions re-simulate exactly, the analysis finds no violation."""
    from cell_controller.offline.analysis import analyse_file, load_run
    from sim_plant.bringup import build_nodes, default_config_dir, run_until_done
    from cell_controller.offline.resimulate import resimulate

    tables, path, _ = default_tables
    recording = tmp_path / "default.mcap"
    nodes = build_nodes(path, default_config_dir() / "tasks.yaml", record=recording,
                        context=ros_context)
    assert run_until_done(nodes, 300, context=ros_context)
    plant, planner, recorder = nodes["sim_plant"], nodes["task_planner"], nodes["recorder"]
    for node in nodes.values():
        node.destroy_node()
    results = planner.results
    assert len(results) == 31 and all(r["status"] == "succeeded" for r in results), results
    # Counted on both sides: what the plant and the planner sent is what the file holds.
    run = load_run(recording)
    assert recorder.counts["/joint_states"] == plant.states_published
    assert recorder.counts["/effort_controller/commands"] == plant.commands_seen
    assert recorder.counts["/task_planner/result"] == len(results) + 1
    assert len(run.time_s) == plant.states_published       # no resends in this run
    assert resimulate(recording, tables).agrees
    from cell_tables.errors import ConfigError
    try:
        other = resimulate(recording, tables, policy="nominal")
    except ConfigError as exc:          # tables compiled without nominal schedules: refused
        assert "nominal" in str(exc)
    else:                               # otherwise another policy takes other decisions
        assert not other.agrees
        assert other.divergence["recorded"] != other.divergence["resimulated"]
    report = analyse_file(recording, tables_path=path, plots_dir=tmp_path / "plots")
    assert report.limit_violations == 0
    assert [t.outcome for t in report.tasks] == ["arrived"] * 31
    assert all(t.peak_effort[0] <= tables.model.effort_limits[0] for t in report.tasks)
    assert all((tmp_path / "plots" / name).read_bytes()[:4] == b"\x89PNG"
               for name in ("phase_plane_pendulum_joint.png", "time_series.png"))


def test_split_by_time(tmp_path):
    from cell_controller.recording.mcap_io import McapRecordingWriter, qos_yaml

    writer = McapRecordingWriter(tmp_path / "timed.mcap", max_duration_s=1.0)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState", qos_yaml([{}]))
    for k in range(100):                                  # 0.1 s apart: 10 per file
        writer.write("/joint_states", _cdr_joint_state(k), 100_000_000 * k)
    writer.close()
    counts = [len(_read_mcap(p)[2]) for p in writer.files]
    assert counts == [10] * 10


# ----------------------------------------------------------------------------- multi-process
@pytest.fixture(params=["pendulum", "puma560"])
def soak_tables(request):
    """The table file of a multi-process run: the default pendulum tables, or the small PUMA
    swath (about a thousand 6-D cells; the PUMA's own node parameters, its 3-joint states)."""
    if request.param == "pendulum":
        return request.getfixturevalue("default_tables")[1]
    return request.getfixturevalue("small_puma_tables")[0]


def _soak(out_dir, tables, **options):
    """A short lockstep run of the nodes as separate processes (sim_plant.soak), with an
    independent counting subscriber; returns the soak's report."""
    from conftest import unique_domain_id
    from sim_plant.soak import run_soak

    # The wall-clock watchdogs well above a loaded machine's starvation: a misfire adds an
    # unstamped command and shifts the lockstep loop (not what these tests check).
    return run_soak(tables, out_dir=out_dir, domain_id=int(unique_domain_id()),
                    fuzz_fraction=0.0, restart_every_s=0.0, mismatch_share=0.0,
                    watchdog_s=5.0, **options)


def _run_counts(recording, times_file):
    """Per topic, the messages of the run (from the first state on) in the recording and at
    the independent counter. Diagnostics a node sends while it waits for the run to start
    reach whoever happens to be discovered by then: not part of the run."""
    import json

    from mcap.reader import make_reader

    with open(recording, "rb") as handle:
        logged = [(c.topic, m.log_time) for _, c, m in make_reader(handle).iter_messages()]
    arrivals = json.loads(Path(times_file).read_text())
    run_topics = ("/joint_states", "/clock")          # the plant's first step sends both
    start_rec = min(t for topic, t in logged if topic in run_topics)
    start_cnt = min(min(arrivals[topic]) for topic in run_topics)
    recorded, counted = {}, {}
    for topic, t in logged:
        if t >= start_rec:
            recorded[topic] = recorded.get(topic, 0) + 1
    for topic, times in arrivals.items():
        n = sum(t >= start_cnt for t in times)
        if n:
            counted[topic] = n
    return recorded, counted


@pytest.mark.slow
@pytest.mark.timeout(1200)      # the PUMA's three runs take minutes on a loaded machine
def test_multi_process_runs_lose_no_message(soak_tables, tmp_path):
    """Issue 10.9: with the recorder in its own process a normal run lost ~5 % of messages
    (the lockstep plant did not wait for listeners in other processes). Three runs; every
    topic's count in the file equals an independent subscriber's, and the states equal what
    the plant says it published. The same on the PUMA (issue 19)."""
    for run in range(3):
        out = tmp_path / f"run{run}"
        report = _soak(out, soak_tables, plant_hours=6 / 3600, seed=run + 1,
                       counter_times=True)
        assert report["node_exits"] == [], report["node_exits"]
        assert report["recordings"][0]["complete"]
        # The planner's first target waited for every target listener the graph shows (a
        # CI run's recorder matched after the first target when one was not counted).
        listeners = report["target_listeners"]
        assert listeners["matched_at_end"] == listeners["waited_for"], listeners
        recorded, counted = _run_counts(out / "soak_0.mcap", out / "counter.json.times.json")
        assert counted["/joint_states"] == report["plant_states_published"] >= 600
        differ = {t: (recorded.get(t), counted.get(t)) for t in set(counted) | set(recorded)
                  if recorded.get(t) != counted.get(t)}
        assert differ == {}, (run, differ)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigkill_recovers_99_percent_from_the_first_state_on(soak_tables, tmp_path):
    """Issue 10.9: after a SIGKILL of the recorder 12 s in, 194 messages were lost in the
    first 2–3 s. Now the recorder is subscribed before the run starts and a killed file gives
    back ≥ 99 % of what was published before its last flush, the first state included; an
    independent reader (rosbags) opens the recovered file. The same on the PUMA (issue 19)."""
    import json
    import signal

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    report = _soak(tmp_path, soak_tables, plant_hours=8 / 3600, counter_times=True,
                   restart_plan=[(5.0, "recorder", signal.SIGKILL)])
    assert report["node_exits"] == [], report["node_exits"]
    killed = next(r for r in report["recordings"] if r["file"] == "soak_0.mcap")
    assert not killed["complete"]
    recovered = tmp_path / "soak_0.recovered.mcap"
    with open(recovered, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        messages = [(c.topic, m.log_time, d) for _, c, m, d in reader.iter_decoded_messages()]
    stamps = [rc_ns(d.header.stamp) for topic, _, d in messages if topic == "/joint_states"]
    assert stamps[0] == 0                                     # the very first state
    assert np.all(np.diff(stamps) == 10_000_000)              # and none missing after it
    # Published before the last flush, as the independent counter saw them: everything it
    # received from the run's first message until the last state the file holds (the two
    # processes' clocks are aligned on that state, not on their own arrival times).
    arrivals = json.loads((tmp_path / "counter.json.times.json").read_text())
    start = min(min(arrivals[t]) for t in ("/joint_states", "/clock"))
    last_state = arrivals["/joint_states"][len(stamps) - 1]
    published_before = sum(start <= t <= last_state for times in arrivals.values()
                           for t in times)
    start_rec = min(t for topic, t, _ in messages if topic in ("/joint_states", "/clock"))
    in_file = sum(t >= start_rec for _, t, _ in messages)
    assert published_before > 1500
    assert in_file >= 0.99 * published_before, (in_file, published_before)
    assert len(_read_rosbags(recovered)) == len(messages)


def rc_ns(stamp):
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def test_recorder_parameters_are_read_only_with_a_reason(ros_context, tmp_path):
    """Issue 9: every parameter is honoured when set or refused; the recorder's all shape the
    file it is writing, so each is read-only and `ros2 param set` says so."""
    from cell_controller.recording.recorder import Recorder

    recorder = Recorder(context=ros_context, parameter_overrides=[
        Parameter("output", value=str(tmp_path / "p.mcap"))])
    try:
        for name, value in [("output", str(tmp_path / "other.mcap")), ("topics", ["/x"]),
                            ("compression", "lz4"), ("chunk_size_bytes", 4096),
                            ("flush_period_s", 0.1), ("max_bytes", 10**6),
                            ("max_duration_s", 5.0)]:
            result = recorder.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and "read-only" in result.reason, name
            descriptor = recorder.describe_parameter(name)
            assert descriptor.read_only and descriptor.description, name
    finally:
        recorder.destroy_node()
    assert not (tmp_path / "other.mcap").exists()
