"""Reads a run's run.mcap with the `mcap` and `mcap-protobuf-support` packages (installed by
the README's test command) and checks it against the run's own files: telemetry.csv,
resolved.toml, summary.json. Used by supervisor/tests/viewer.rs; exits non-zero naming what
is wrong.

    python3 check_mcap.py RUN_DIR [--status STATUS] [--log TEXT]

STATUS: what the `result` metadata must say (completed, the default, with summary.json's
final_state_sha256; diverged, interrupted, failed: without summary.json). TEXT: some /log
message must contain it.
"""

import argparse

import csv
import json
import math
import sys
import tomllib
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def logged_steps(rows, agent, dt, log_every):
    """The steps the log records of `agent` (telemetry.csv's `rows`): every `log_every`-th
    step and the last recorded one."""
    steps = [round(float(r["t_s"]) / dt) for r in rows if int(r["agent"]) == agent]
    logged = [k for k in steps if k % log_every == 0]
    if steps and steps[-1] % log_every != 0:
        logged.append(steps[-1])
    return logged


def fail(msg):
    print(f"check_mcap: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--status", default="completed")
    ap.add_argument("--log", default=None)
    args = ap.parse_args()
    run = Path(args.run)
    resolved_text = (run / "resolved.toml").read_text()
    resolved = tomllib.loads(resolved_text)
    sc = resolved["scenario"]
    dt = sc["dt_s"]
    dt_ns = round(dt * 1e9)
    log_every = round(sc["output"]["log_interval_s"] / dt)
    with open(run / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    agents = sorted({int(r["agent"]) for r in rows})
    if not rows:
        # A run that stopped before its first row logged no channel but /log.
        agents = []
    elif agents != list(range(1, len(agents) + 1)):
        fail(f"telemetry.csv agents {agents}")
    n = len(agents)

    with open(run / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section: the file was not finished")
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        want = {"/log": "foxglove.Log"}
        if rows:
            want.update({"/leader/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransforms",
                         "/scene": "foxglove.SceneUpdate"})
        for i in agents:
            want[f"/auv_{i}/pose"] = "foxglove.PoseInFrame"
            want[f"/auv_{i}/reference"] = "foxglove.PoseInFrame"
            want[f"/auv_{i}/telemetry"] = "shoal.Telemetry"
        for topic, schema in want.items():
            if topic not in channels:
                fail(f"no channel {topic} (channels: {sorted(channels)})")
            c = channels[topic]
            s = schemas[c.schema_id]
            if (s.name, s.encoding, c.message_encoding) != (schema, "protobuf", "protobuf"):
                fail(f"{topic}: schema {s.name}/{s.encoding}, messages {c.message_encoding}")

        poses = {i: [] for i in agents}
        telemetry = {i: [] for i in agents}
        logs = []
        medium, medium_scene = [], []
        shared = sc.get("channel", {}).get("medium") == "shared"
        if shared:
            for topic, schema in [("/medium", "shoal.Medium"), ("/medium/scene", "foxglove.SceneUpdate")]:
                if topic not in channels or schemas[channels[topic].schema_id].name != schema:
                    fail(f"a run on the shared medium has no {topic} of {schema}")
        for schema, channel, message, proto in reader.iter_decoded_messages():
            if message.log_time % dt_ns != 0:
                fail(f"{channel.topic}: log time {message.log_time} ns is not a multiple of h")
            parts = channel.topic.split("/")
            if len(parts) == 3 and parts[1].startswith("auv_"):
                i = int(parts[1][4:])
                if parts[2] == "pose":
                    poses[i].append((message.log_time, proto))
                elif parts[2] == "telemetry":
                    telemetry[i].append((message.log_time, proto))
            elif channel.topic == "/log":
                logs.append(proto.message)
            elif channel.topic == "/medium":
                medium.append(proto)
            elif channel.topic == "/medium/scene":
                medium_scene.extend(e.id for e in proto.entities)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}

    # One pose per logged step: the rows at multiples of the log interval, and the last row.
    for i in agents:
        expect = logged_steps(rows, i, dt, log_every)
        got = [t // dt_ns for t, _ in poses[i]]
        if got != expect:
            fail(f"agent {i}: {len(got)} poses at steps {got[:3]}...{got[-3:]}, "
                 f"expected {len(expect)} at {expect[:3]}...{expect[-3:]}")
        if [t for t, _ in telemetry[i]] != [t for t, _ in poses[i]]:
            fail(f"agent {i}: telemetry and pose messages at different times")
        for t, p in poses[i]:
            if p.timestamp.seconds * 1_000_000_000 + p.timestamp.nanos != t:
                fail(f"agent {i}: pose timestamp differs from its log time {t}")

    # The last pose and telemetry message of agent 3 against the last row of telemetry.csv.
    a = 3 if n >= 3 else n
    last = [r for r in rows if int(r["agent"]) == a][-1] if rows else None
    if last is not None:
        check_last(a, last, poses, telemetry)
    check_rest(args, run, sc, n, metadata, attachments, logs, resolved_text)
    said = ""
    if shared and args.status == "completed":
        said = check_medium(run, medium, medium_scene)
    print(f"ok: {n} agents, {len(poses[a]) if n else 0} poses each, "
          f"last at step {poses[a][-1][0] // dt_ns if n else None}, "
          f"result {metadata.get('result', {}).get('status')}, last log: {logs[-1] if logs else None}{said}")


def check_medium(run, medium, medium_scene):
    """/medium's transmissions and fates against summary.json's counts per modem, and
    /medium/scene: an entity for each of them."""
    modems = json.loads((run / "summary.json").read_text())["medium"]["modems"]
    got = {m["node"]: {"sent": 0, "received": 0, "snr": 0, "collision": 0, "half_duplex": 0} for m in modems}
    fates = 0
    for m in medium:
        for t in m.transmissions:
            got[t.node]["sent"] += 1
        for r in m.receptions:
            got[r.to][r.fate] += 1
            fates += 1
    for m in modems:
        want = {"sent": m["sent"], "received": m["received"], "snr": m["lost_snr"],
                "collision": m["lost_collision"], "half_duplex": m["lost_half_duplex"]}
        if got[m["node"]] != want:
            fail(f"/medium of node {m['node']}: {got[m['node']]}, summary.json {want}")
    sent = sum(m["sent"] for m in modems)
    drawn_tx = sum(1 for e in medium_scene if e.startswith("transmission/"))
    drawn_fates = sum(1 for e in medium_scene if e.startswith("fate/"))
    if (drawn_tx, drawn_fates) != (sent, fates):
        fail(f"/medium/scene draws {drawn_tx} transmissions and {drawn_fates} fates, /medium has {sent} and {fates}")
    return f", medium: {sent} transmissions, {fates} fates"



def check_last(a, last, poses, telemetry):
    _, pose = poses[a][-1]
    q = pose.pose.orientation
    psi = 2.0 * math.atan2(q.z, q.w)
    d_psi = math.remainder(psi - float(last["psi_rad"]), 2.0 * math.pi)
    for what, got, exp in [("x", pose.pose.position.x, float(last["x_m"])),
                           ("y", pose.pose.position.y, float(last["y_m"]))]:
        if abs(got - exp) > 1e-9:
            fail(f"agent {a}: last pose {what} = {got}, telemetry.csv {exp}")
    if abs(d_psi) > 1e-9 or pose.frame_id != "world":
        fail(f"agent {a}: last pose psi differs by {d_psi} (frame {pose.frame_id!r})")
    _, tel = telemetry[a][-1]
    for col, text in last.items():
        got = getattr(tel, col)
        if not tel.HasField(col) or (float(got) != float(text)):
            fail(f"agent {a}: telemetry field {col} = {got}, telemetry.csv {text}")


def check_rest(args, run, sc, n, metadata, attachments, logs, resolved_text):
    # Metadata and the attachment.
    run_meta = metadata.get("run")
    if not run_meta or run_meta.get("scenario") != sc["name"] or (n and run_meta.get("agents") != str(n)):
        fail(f"metadata run: {run_meta}")
    result = metadata.get("result", {})
    if args.status != "completed":
        if result.get("status") != args.status or (run / "summary.json").exists():
            fail(f"a run that {args.status}: metadata result {result}")
    else:
        sha = json.loads((run / "summary.json").read_text())["final_state_sha256"]
        if result.get("status") != "completed" or result.get("final_state_sha256") != sha:
            fail(f"metadata result {result}, summary.json sha {sha}")
    if attachments.get("resolved.toml") != resolved_text.encode():
        fail("the resolved.toml attachment differs from the file")
    if not logs or not logs[-1]:
        fail("no /log messages")
    if args.log is not None and not any(args.log in m for m in logs):
        fail(f"no /log message contains {args.log!r}: {logs}")


if __name__ == "__main__":
    main()
