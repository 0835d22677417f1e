"""Reads a completed run's run.mcap with Rerun's own MCAP importer (`rerun-sdk`, installed by
the README's test command) and checks what Rerun makes of it against the run's files:
telemetry.csv, resolved.toml, summary.json. Used by supervisor/tests/viewer.rs; exits
non-zero naming what is wrong.

    python3 check_rerun.py RUN_DIR

Rerun (0.46) decodes foxglove.PoseInFrame as InstancePoses3D (float32) in a CoordinateFrame,
foxglove.FrameTransforms as Transform3D, foxglove.Log as TextLog, and any other protobuf
message (shoal.Telemetry, shoal.Links, foxglove.SceneUpdate) as a struct of its fields; the
metadata records and the attachment as entities of their own.
"""

import csv
import json
import math
import sys
import tomllib
from pathlib import Path

import pyarrow as pa
from rerun.chunk import McapReader

from check_mcap import logged_steps


def fail(msg):
    print(f"check_rerun: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    if len(sys.argv) != 2:
        fail("usage: check_rerun.py RUN_DIR")
    run = Path(sys.argv[1])
    sc = tomllib.loads((run / "resolved.toml").read_text())["scenario"]
    dt_ns = round(sc["dt_s"] * 1e9)
    log_every = round(sc["output"]["log_interval_s"] / sc["dt_s"])
    with open(run / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    agents = sorted({int(r["agent"]) for r in rows})
    if not agents:
        fail("telemetry.csv has no rows")

    # Every decoded chunk's columns, entity by entity, in log-time order.
    entities = {}
    reader = McapReader(run / "run.mcap", timeline_type="duration_ns")
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        # Times as integer nanoseconds (Python's timedelta would round them to microseconds).
        columns = {
            f.name: (batch.column(f.name).cast(pa.int64()) if pa.types.is_duration(f.type)
                     else batch.column(f.name)).to_pylist()
            for f in batch.schema
        }
        entities.setdefault(chunk.entity_path, []).append(columns)

    def column(entity, name):
        """(log time ns, value) of every row of `entity` that has column `name`."""
        out = []
        for batch in entities.get(entity, []):
            if name in batch:
                times = batch.get("message_log_time", [None] * len(batch[name]))
                out.extend((t, v) for t, v in zip(times, batch[name]))
        out.sort(key=lambda tv: -1 if tv[0] is None else tv[0])
        return out

    a = 3 if len(agents) >= 3 else agents[-1]
    last = [r for r in rows if int(r["agent"]) == a][-1]
    for i in agents:
        expect = [k * dt_ns for k in logged_steps(rows, i, sc["dt_s"], log_every)]
        translations = column(f"/auv_{i}/pose", "InstancePoses3D:translations")
        quaternions = column(f"/auv_{i}/pose", "InstancePoses3D:quaternions")
        frames = column(f"/auv_{i}/pose", "CoordinateFrame:frame")
        if [t for t, _ in translations] != expect:
            fail(f"agent {i}: Rerun decoded {len(translations)} poses, the run logged {len(expect)}")
        if {tuple(v) for _, v in frames} != {("world",)}:
            fail(f"agent {i}: pose frames {sorted({tuple(v) for _, v in frames})}")
        telemetry = column(f"/auv_{i}/telemetry", "shoal.Telemetry:message")
        if [t for t, _ in telemetry] != expect:
            fail(f"agent {i}: {len(telemetry)} telemetry messages, {len(expect)} poses")
        if i != a:
            continue
        # The last pose (float32 in Rerun) and telemetry message against telemetry.csv.
        (x, y, z), = translations[-1][1]
        (qx, qy, qz, qw), = quaternions[-1][1]
        psi = 2.0 * math.atan2(qz, qw)
        d_psi = math.remainder(psi - float(last["psi_rad"]), 2.0 * math.pi)
        for what, got, want in [("x", x, float(last["x_m"])), ("y", y, float(last["y_m"]))]:
            if abs(got - want) > 1e-6 * max(1.0, abs(want)):
                fail(f"agent {a}: last pose {what} = {got} in Rerun, telemetry.csv {want}")
        if z != 0.0 or qx != 0.0 or qy != 0.0 or abs(d_psi) > 1e-6:
            fail(f"agent {a}: last pose z {z}, quaternion {(qx, qy, qz, qw)}, psi off by {d_psi}")
        message, = telemetry[-1][1]
        for col, text in last.items():
            if col not in message or float(message[col]) != float(text):
                fail(f"agent {a}: telemetry {col} = {message.get(col)} in Rerun, csv {text}")

    # The frames: enu → world → every vehicle and the leader.
    children = {v[0] for _, v in column("/tf", "Transform3D:child_frame")}
    want = {"world", "leader"} | {f"auv_{i}" for i in agents}
    if children != want:
        fail(f"/tf child frames {sorted(children)}, expected {sorted(want)}")
    parents = {v[0] for _, v in column("/tf", "Transform3D:parent_frame")}
    if parents != {"enu", "world"}:
        fail(f"/tf parent frames {sorted(parents)}")
    logs = [v[0] for _, v in column("/log", "TextLog:text")]
    if not logs or "run of" not in logs[0]:
        fail(f"/log as TextLog: {logs[:2]}")
    scene = column("/scene", "foxglove.SceneUpdate:message")
    if not scene:
        fail("no /scene messages")

    # Metadata and the attachment.
    result = column("/__mcap_metadata", "result")
    result = {kv["first"]: kv["second"] for kv in result[-1][1][0]} if result else {}
    sha = json.loads((run / "summary.json").read_text())["final_state_sha256"]
    if result.get("final_state_sha256") != sha or result.get("status") != "completed":
        fail(f"metadata result in Rerun {result}, summary.json sha {sha}")
    attached = column("/__mcap_attachments", "data")
    if not attached or bytes(attached[0][1][0]) != (run / "resolved.toml").read_bytes():
        fail("the resolved.toml attachment differs from the file in Rerun")
    print(f"ok: Rerun decoded {len(agents)} agents, {len(expect)} poses each, "
          f"{len(scene)} scene updates, {len(logs)} log lines, result {result.get('status')}")


if __name__ == "__main__":
    main()
