"""ROS 2 without ROS (issue 26), checked with independent implementations and no ROS
installation: the bag with the `rosbags` package (its rosbag2 reader and its ROS 2 Jazzy
typestore: CDR and REP 2011 type hashes), the live topics and the vehicle driven from ROS 2
with an `eclipse-zenoh` session that plays rmw_zenoh's router and a ROS 2 node.

The bag needs nothing but the default build. The live tests need `supervisor` built with the
`ros2` feature (`cargo build --release --features ros2`); without it they are skipped,
saying so, unless SHOAL_REQUIRE_ROS2=1 (.ci/run sets it after building every feature), when
they fail."""

import json
import math
import os
import re
import socket
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, read_telemetry

import zenoh
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

TS = get_typestore(Stores.ROS2_JAZZY)
REQUIRED = os.environ.get("SHOAL_REQUIRE_ROS2") == "1"
DT_NS = 20_000_000  # the paper scenario's h = 0.02 s
EVERY = 5  # output.log_interval_s = 0.1 s


def topics(n: int) -> dict:
    """The documented topics (src/output/ros2/mod.rs) and their types."""
    t = {}
    for i in range(1, n + 1):
        t[f"/auv_{i}/pose"] = "geometry_msgs/msg/PoseStamped"
        t[f"/auv_{i}/odom"] = "nav_msgs/msg/Odometry"
        t[f"/auv_{i}/wrench"] = "geometry_msgs/msg/WrenchStamped"
        t[f"/auv_{i}/reference"] = "geometry_msgs/msg/PoseStamped"
    t["/leader/pose"] = "geometry_msgs/msg/PoseStamped"
    t["/leader/odom"] = "nav_msgs/msg/Odometry"
    t["/tf"] = "tf2_msgs/msg/TFMessage"
    t["/formation/markers"] = "visualization_msgs/msg/MarkerArray"
    t["/clock"] = "rosgraph_msgs/msg/Clock"
    return t


def logged_steps(steps: int) -> list:
    """The documented cadence: every log interval, and the last telemetry row (every step)."""
    ks = list(range(0, steps, EVERY))
    if ks[-1] != steps - 1:
        ks.append(steps - 1)
    return ks


def dds(msgtype: str) -> str:
    pkg, _, name = msgtype.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def key(domain: int, topic: str, msgtype: str) -> str:
    """rmw_zenoh's data key expression (docs/design.md), computed here."""
    return f"{domain}/{topic.lstrip('/')}/{dds(msgtype)}/{TS.hash_rihs01(msgtype)}"


def yaw(q) -> float:
    assert q.x == 0.0 and q.y == 0.0
    return 2.0 * math.atan2(q.z, q.w)


def same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < 1e-9


def rows_by_agent(run_dir: Path):
    header, rows = read_telemetry(run_dir)
    col = {c: i for i, c in enumerate(header)}
    by = {}
    for r in rows:
        by.setdefault(int(r[col["agent"]]), []).append(r)
    return col, {a: np.array(v) for a, v in by.items()}


def check_vehicle_messages(msgs: dict, col: dict, rows: np.ndarray, i: int, skip=()):
    """Every message of vehicle i's topics equals its telemetry row of the same t to 1e-9."""
    by_t = {round(r[col["t_s"]] * 1e9 / DT_NS): r for r in rows}
    for topic in ("pose", "odom", "wrench", "reference"):
        if topic in skip:
            continue
        for ns, m in msgs[f"/auv_{i}/{topic}"]:
            r = by_t[ns // DT_NS]
            st = m.header.stamp
            assert st.sec * 10**9 + st.nanosec == ns
            if topic == "pose":
                p = m.pose
                assert m.header.frame_id == "map_ned"
                assert abs(p.position.x - r[col["x_m"]]) < 1e-9
                assert abs(p.position.y - r[col["y_m"]]) < 1e-9
                assert same_angle(yaw(p.orientation), r[col["psi_rad"]])
            elif topic == "odom":
                assert (m.header.frame_id, m.child_frame_id) == ("map_ned", f"auv_{i}")
                p, tw = m.pose.pose, m.twist.twist
                assert abs(p.position.x - r[col["x_m"]]) < 1e-9
                assert abs(p.position.y - r[col["y_m"]]) < 1e-9
                assert same_angle(yaw(p.orientation), r[col["psi_rad"]])
                assert abs(tw.linear.x - r[col["u_m_s"]]) < 1e-9
                assert abs(tw.linear.y - r[col["v_m_s"]]) < 1e-9
                assert abs(tw.angular.z - r[col["r_rad_s"]]) < 1e-9
            elif topic == "wrench":
                assert m.header.frame_id == f"auv_{i}"
                w = m.wrench
                assert abs(w.force.x - r[col["tau_u_n"]]) < 1e-9
                assert abs(w.force.y - r[col["tau_v_n"]]) < 1e-9
                assert abs(w.torque.z - r[col["tau_r_nm"]]) < 1e-9
            else:
                p = m.pose
                assert abs(p.position.x - r[col["ref_x_m"]]) < 1e-9
                assert abs(p.position.y - r[col["ref_y_m"]]) < 1e-9
                assert same_angle(yaw(p.orientation), r[col["ref_psi_rad"]])


# ---------------------------------------------------------------------------------------
# The bag


def test_the_bag_is_a_rosbag2_bag_of_every_topic_equal_to_the_telemetry(cli):
    out = cli("--topology", "topologies/ring.toml", "--duration-s", "3.06", "--in-process", "--ros2-bag")
    bag = out / "rosbag"
    steps = 153  # 3.06 s / 0.02 s
    ks = logged_steps(steps)
    assert ks[-1] == 152 and 152 % EVERY != 0, "the last row falls between logged steps"
    want = topics(5)
    msgs = {t: [] for t in want}
    schemas = {}
    with Reader(bag) as r:
        assert r.ros_distro == "jazzy"
        conns = {c.topic: c for c in r.connections}
        # The metadata lists every topic with its type, count and REP 2011 hash.
        assert {t: c.msgtype for t, c in conns.items()} == want
        for t, c in conns.items():
            assert c.msgcount == len(ks), t
            assert c.digest == TS.hash_rihs01(c.msgtype), t
            q = c.ext.offered_qos_profiles
            assert len(q) == 1 and q[0].depth == 10 and q[0].reliability.name == "RELIABLE", t
            # The schema in the file defines the type: a typestore of the bag's schemas alone
            # gives the same hash and reads the messages.
            own = get_typestore(Stores.EMPTY)
            own.register(get_types_from_msg(c.msgdef.data, c.msgtype))
            assert own.hash_rihs01(c.msgtype) == c.digest, t
            schemas[t] = own
        for conn, t, raw in r.messages():
            m = TS.deserialize_cdr(raw, conn.msgtype)
            assert schemas[conn.topic].deserialize_cdr(raw, conn.msgtype) is not None
            msgs[conn.topic].append((t, m))
    meta = (bag / "metadata.yaml").read_text()
    for t, ty in want.items():
        assert f"name: {t}\n" in meta and f"type: {ty}\n" in meta
    col, rows = rows_by_agent(out)
    for i in range(1, 6):
        # Every logged step, and the last row's values to 1e-9.
        assert [ns // DT_NS for ns, _ in msgs[f"/auv_{i}/pose"]] == ks
        check_vehicle_messages(msgs, col, rows[i], i)
        last = rows[i][-1]
        _, odom = msgs[f"/auv_{i}/odom"][-1]
        assert odom.header.stamp.sec * 10**9 + odom.header.stamp.nanosec == round(last[col["t_s"]] * 1e9)
        assert abs(odom.twist.twist.linear.x - last[col["u_m_s"]]) < 1e-9
    # The leader's pose is telemetry's leader_*; its twist is its velocity in its body frame.
    r1 = {round(r[col["t_s"]] * 1e9 / DT_NS): r for r in rows[1]}
    for ns, m in msgs["/leader/odom"]:
        r = r1[ns // DT_NS]
        assert abs(m.pose.pose.position.x - r[col["leader_x_m"]]) < 1e-9
        assert same_angle(yaw(m.pose.pose.orientation), r[col["leader_psi_rad"]])
        assert m.child_frame_id == "leader"
    # The leader's velocity on the paper's orbit η₀ = (80 sin t, 80 cos t, a sin t): speed 80
    # m/s whatever its heading, and ψ̇₀ = a cos t (a from telemetry's ψ₀ = a sin t).
    ns, m = msgs["/leader/odom"][-1]
    t = ns * 1e-9
    speed = math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)
    assert abs(speed - 80.0) < 1e-6, speed
    a = r1[ns // DT_NS][col["leader_psi_rad"]] / math.sin(t)
    assert abs(m.twist.twist.angular.z - a * math.cos(t)) < 1e-6
    # /clock: monotone, one per logged step.
    clock = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in msgs["/clock"]]
    assert clock == [k * DT_NS for k in ks]
    # /tf: map -> map_ned (NED in ENU), map_ned -> leader and every auv_<i>.
    _, tf = msgs["/tf"][-1]
    pairs = [(x.header.frame_id, x.child_frame_id) for x in tf.transforms]
    assert pairs == [("map", "map_ned"), ("map_ned", "leader")] + [("map_ned", f"auv_{i}") for i in range(1, 6)]
    rot = tf.transforms[0].transform.rotation
    assert abs(rot.x - math.sqrt(0.5)) < 1e-15 and abs(rot.y - math.sqrt(0.5)) < 1e-15 and rot.w == 0.0
    # The markers: five hulls, the leader, the ring's links (two points each).
    _, ma = msgs["/formation/markers"][-1]
    assert [(m.ns, m.id) for m in ma.markers] == [("hulls", i) for i in range(1, 6)] + [("leader", 0), ("links", 0)]
    links = ma.markers[-1]
    assert links.type == 5 and len(links.points) % 2 == 0 and len(links.points) >= 10
    hull = ma.markers[0]
    assert hull.type == 2 and hull.scale.x > hull.scale.y > 0


def test_the_scenario_key_writes_the_bag_and_a_run_without_it_leaves_none(cli, tmp_path):
    scenario = tmp_path / "bag.toml"
    text = (ROOT / "scenarios/paper.toml").read_text()
    assert text.count("[output]\n") == 1
    scenario.write_text(text.replace("[output]\n", "[output]\nros2_bag = true\n"))
    out = cli("--topology", "ring:5", "--scenario", str(scenario), "--duration-s", "0.5", "--in-process")
    assert (out / "rosbag" / "metadata.yaml").is_file()
    # The same directory again without the bag: the old one is gone, not left stale.
    proc = subprocess.run(
        [str(ROOT / "target/release/supervisor"), "--topology", "ring:5", "--duration-s", "0.5",
         "--in-process", "--out", str(out), "--quiet"],
        cwd=ROOT, capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert not (out / "rosbag").exists()


# ---------------------------------------------------------------------------------------
# Live: a zenoh session in router mode stands in for rmw_zenohd and for ROS 2 nodes.

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router(port: int):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # The Python package's zenoh would make a shared-memory segment in /dev/shm and leave it.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return zenoh.open(conf)


@pytest.fixture(autouse=True)
def nothing_left_in_dev_shm(no_shm_left):
    """Every test of this file checks /dev/shm as a whole (conftest's `no_shm_left`)."""


@pytest.fixture(scope="module")
def ros2_supervisor():
    """target/release/supervisor if it has the `ros2` feature; `--ros2` with no router there
    must fail with exit status 2, naming the router, and write nothing."""
    binary = ROOT / "target/release/supervisor"
    out = Path(f"/tmp/shoal-ros2-probe-{os.getpid()}")
    port = free_port()
    t0 = time.monotonic()
    proc = subprocess.run(
        [str(binary), "--topology", "ring:5", "--duration-s", "0.1", "--in-process", "--ros2",
         "--ros2-router", f"tcp/127.0.0.1:{port}", "--out", str(out), "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert not out.exists(), "nothing is written when the router is not there"
    if "needs the 'ros2' feature" in proc.stderr:
        if REQUIRED:
            raise AssertionError(f"SHOAL_REQUIRE_ROS2=1 but {binary} lacks the ros2 feature")
        pytest.skip(f"{binary} was built without the `ros2` feature (cargo build --release --features ros2); .ci/run builds it and runs these tests")
    assert f"no zenoh router reachable at tcp/127.0.0.1:{port}" in proc.stderr, proc.stderr
    assert time.monotonic() - t0 < 30, "it says so instead of hanging"
    return binary


TOKEN = re.compile(
    r"^@ros2_lv/(?P<domain>\d+)/(?P<zid>[0-9a-f]+)/(?P<nid>\d+)/(?P<eid>\d+)/(?P<kind>NN|MP|MS|SS|SC)"
    r"/(?P<enclave>[^/]+)/(?P<ns>[^/]+)/(?P<node>[^/]+)"
    r"(?:/(?P<topic>[^/]+)/(?P<type>[^/]+)/(?P<hash>RIHS01_[0-9a-f]{64})/(?P<qos>[^/]+))?$"
)
# <reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>
QOS = re.compile(r"^(\d*):(\d*):(\d*),(\d*):(\d*),(\d*):(\d*),(\d*):(\d*),(\d*),(\d*)$")


def test_live_topics_in_rmw_zenohs_layout(ros2_supervisor, tmp_path):
    port, domain = free_port(), 7
    s = router(port)
    try:
        got = {}
        subs = []
        want = topics(5)
        for topic, ty in want.items():
            def cb(sample, topic=topic, ty=ty):
                a = bytes(sample.attachment.to_bytes()) if sample.attachment is not None else b""
                got.setdefault(topic, []).append((bytes(sample.payload.to_bytes()), a))
            subs.append(s.declare_subscriber(key(domain, topic, ty), cb))
        tokens = []
        ls = s.liveliness().declare_subscriber(
            "@ros2_lv/**", lambda smp: tokens.append((str(smp.key_expr), str(smp.kind)))
        )
        out = tmp_path / "live"
        t0 = time.time_ns()
        proc = subprocess.run(
            [str(ros2_supervisor), "--topology", "topologies/ring.toml", "--duration-s", "1.04",
             "--in-process", "--ros2", str(domain), "--ros2-router", f"tcp/127.0.0.1:{port}",
             "--out", str(out), "--quiet"],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )
        assert proc.returncode == 0, proc.stderr
        deadline = time.monotonic() + 10
        ks = logged_steps(52)
        while time.monotonic() < deadline and len(got.get("/clock", [])) < len(ks):
            time.sleep(0.05)
        time.sleep(0.2)
        # Every message of every topic, decoded by rosbags' CDR deserialiser.
        assert set(got) == set(want)
        msgs = {}
        for topic, samples in got.items():
            assert len(samples) == len(ks), topic
            gids = set()
            for n, (payload, att) in enumerate(samples, start=1):
                assert payload[:4] == b"\x00\x01\x00\x00", "CDR little endian"
                assert len(att) == 33 and att[16] == 16, "the attachment: seq, stamp, GID"
                seq, stamp = struct.unpack("<qq", att[:16])
                assert seq == n and t0 <= stamp <= time.time_ns()
                gids.add(att[17:])
            assert len(gids) == 1, "one publisher, one GID"
            msgs[topic] = [
                (TS.deserialize_cdr(p, want[topic]).header.stamp if want[topic] not in (
                    "tf2_msgs/msg/TFMessage", "visualization_msgs/msg/MarkerArray", "rosgraph_msgs/msg/Clock")
                 else None, TS.deserialize_cdr(p, want[topic])) for p, _ in samples
            ]
        col, rows = rows_by_agent(out)
        for i in range(1, 6):
            stamped = {t: [(st.sec * 10**9 + st.nanosec, m) for st, m in msgs[t]] for t in
                       (f"/auv_{i}/pose", f"/auv_{i}/odom", f"/auv_{i}/wrench", f"/auv_{i}/reference")}
            assert [ns // DT_NS for ns, _ in stamped[f"/auv_{i}/pose"]] == ks
            check_vehicle_messages(stamped, col, rows[i], i)
        # The tokens, field by field against the design doc's grammar.
        put = [k for k, kind in tokens if kind.endswith("PUT")]
        gone = [k for k, kind in tokens if kind.endswith("DELETE")]
        assert sorted(put) == sorted(gone), "every token is withdrawn at the end"
        parsed = [TOKEN.match(k) for k in put]
        assert all(parsed), [k for k, p in zip(put, parsed) if not p]
        nodes = [p for p in parsed if p["kind"] == "NN"]
        assert len(nodes) == 1
        node = nodes[0]
        assert (node["domain"], node["nid"], node["eid"], node["enclave"], node["ns"], node["node"]) == (
            str(domain), node["nid"], node["nid"], "%", "%", "shoal")
        assert node["topic"] is None
        pubs = {p["topic"]: p for p in parsed if p["kind"] == "MP"}
        assert set(pubs) == {"%" + t[1:].replace("/", "%") for t in want}
        eids = set()
        for t, ty in want.items():
            p = pubs["%" + t[1:].replace("/", "%")]
            assert (p["domain"], p["zid"], p["nid"], p["node"]) == (str(domain), node["zid"], node["nid"], "shoal")
            assert p["type"] == dds(ty) and p["hash"] == TS.hash_rihs01(ty)
            q = QOS.match(p["qos"])
            assert q, p["qos"]
            # Reliable, volatile, keep last (rmw_zenoh's defaults: empty) with depth 10.
            assert q.groups() == ("", "", "", "10") + ("",) * 7, p["qos"]
            assert p["qos"] == "::,10:,:,:,,"
            eids.add(p["eid"])
        assert len(eids) == len(want) and node["eid"] not in eids
    finally:
        s.close()


def tau_of(k: int):
    return (40.0 * math.sin(0.1 * k), 15.0 * math.cos(0.05 * k), 4.0 * math.sin(0.03 * k))


def controller(s, domain: int, vehicle: int, stop_after=None, frame=None):
    """A ROS 2 node as rmw_zenoh would carry it: on each /auv_V/odom at t_k, publishes
    /auv_V/cmd_wrench stamped t_k with τ = tau_of(k) (CDR and the attachment)."""
    WS = TS.types["geometry_msgs/msg/WrenchStamped"]
    H, T = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
    W, V = TS.types["geometry_msgs/msg/Wrench"], TS.types["geometry_msgs/msg/Vector3"]
    pub = s.declare_publisher(key(domain, f"/auv_{vehicle}/cmd_wrench", "geometry_msgs/msg/WrenchStamped"))
    sent = []

    def on_odom(sample):
        m = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), "nav_msgs/msg/Odometry")
        st = m.header.stamp
        k = (st.sec * 10**9 + st.nanosec) // DT_NS
        if stop_after is not None and k >= stop_after:
            return
        x, y, n = tau_of(k)
        if frame is not None:
            # First a command in the wrong frame (ignored), then the right one.
            bad = WS(header=H(stamp=T(sec=st.sec, nanosec=st.nanosec), frame_id=frame),
                     wrench=W(force=V(x=1e6, y=0.0, z=0.0), torque=V(x=0.0, y=0.0, z=0.0)))
            pub.put(bytes(TS.serialize_cdr(bad, "geometry_msgs/msg/WrenchStamped")))
        msg = WS(header=H(stamp=T(sec=st.sec, nanosec=st.nanosec), frame_id=f"auv_{vehicle}"),
                 wrench=W(force=V(x=x, y=y, z=0.0), torque=V(x=0.0, y=0.0, z=n)))
        sent.append(k)
        att = struct.pack("<qqB", len(sent), time.time_ns(), 16) + bytes(range(16))
        pub.put(bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped")), attachment=att)

    sub = s.declare_subscriber(key(domain, f"/auv_{vehicle}/odom", "nav_msgs/msg/Odometry"), on_odom)
    return pub, sub, sent


def test_a_ros2_node_drives_a_vehicle_with_the_bits_of_the_library_api(ros2_supervisor, tmp_path):
    import shoal

    port = free_port()
    s = router(port)
    try:
        clock = []
        cs = s.declare_subscriber(key(0, "/clock", "rosgraph_msgs/msg/Clock"),
                                  lambda smp: clock.append(bytes(smp.payload.to_bytes())))
        cmd_tokens = []
        ls = s.liveliness().declare_subscriber(
            "@ros2_lv/**", lambda smp: cmd_tokens.append(str(smp.key_expr)) if "/MS/" in str(smp.key_expr) else None)
        pub, sub, sent = controller(s, 0, 2, frame="map")
        out = tmp_path / "ext"
        proc = subprocess.run(
            [str(ros2_supervisor), "--topology", "topologies/ring.toml", "--duration-s", "2",
             "--ros2-external", "2", "--ros2-router", f"tcp/127.0.0.1:{port}", "--out", str(out), "--quiet"],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )
        assert proc.returncode == 0, proc.stderr
        # A command for every step, in order (a state the node was sent again, because its
        # command was late, is answered again: the same command).
        assert list(dict.fromkeys(sent)) == list(range(100)), sent
        # /clock every step (the driver's), so that a use_sim_time node follows each step.
        stamps = [TS.deserialize_cdr(c, "rosgraph_msgs/msg/Clock").clock for c in clock]
        assert [c.sec * 10**9 + c.nanosec for c in stamps] == [k * DT_NS for k in range(100)]
        assert any("/MS/%/%/shoal/%auv_2%cmd_wrench/geometry_msgs::msg::dds_::WrenchStamped_/" in t for t in cmd_tokens)
    finally:
        s.close()
    summary = json.loads((out / "summary.json").read_text())
    # The same τ sequence through the library's external-vehicle API: the same bits.
    sim = shoal.Sim(ROOT / "topologies/ring.toml", duration_s=2.0, external=[2])
    k = 0
    while sim.steps_left:
        sim.step(1, tau={2: tau_of(k)})
        k += 1
    r = sim.finish()
    assert r.summary["final_state_sha256"] == summary["final_state_sha256"]
    # And vehicle 2's telemetry τ is what the node sent.
    col, rows = rows_by_agent(out)
    for row in rows[2]:
        kk = round(row[col["t_s"]] / 0.02)
        assert np.allclose([row[col["tau_u_n"]], row[col["tau_v_n"]], row[col["tau_r_nm"]]], tau_of(kk), rtol=0, atol=0)


def test_a_missing_command_times_out_naming_the_topic_and_the_step(ros2_supervisor, tmp_path):
    port = free_port()
    s = router(port)
    try:
        pub, sub, sent = controller(s, 3, 4, stop_after=10)
        out = tmp_path / "timeout"
        t0 = time.monotonic()
        proc = subprocess.run(
            [str(ros2_supervisor), "--topology", "topologies/ring.toml", "--duration-s", "2",
             "--ros2", "3", "--ros2-external", "4", "--step-timeout-s", "1",
             "--ros2-router", f"tcp/127.0.0.1:{port}", "--out", str(out), "--quiet"],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )
        assert proc.returncode == 1, proc.stderr
        assert "vehicle 4: no command on /auv_4/cmd_wrench stamped t = 0.2 s (step 10) within 1 s" in proc.stderr, proc.stderr
        assert time.monotonic() - t0 < 30
        # The outputs so far are kept.
        assert (out / "telemetry.csv").is_file()
        assert (out / "run.mcap").is_file()
    finally:
        s.close()


def test_external_vehicles_need_the_in_process_backend_and_an_agent(ros2_supervisor, tmp_path):
    for args, says in [
        (["--ros2-external", "9"], "external vehicle 9 is not an agent"),
        (["--ros2-external", "0"], "must be an agent id"),
    ]:
        proc = subprocess.run(
            [str(ros2_supervisor), "--topology", "topologies/ring.toml", "--duration-s", "0.1",
             *args, "--out", str(tmp_path / "bad"), "--quiet"],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )
        assert proc.returncode == 2, proc.stderr
        assert says in proc.stderr, proc.stderr
        assert not (tmp_path / "bad").exists()
