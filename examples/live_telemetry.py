"""Subscribe live to one agent's shoal telemetry from Python (iceoryx2 0.10.0).

    pip install iceoryx2==0.10.0
    target/release/supervisor --topology topologies/ring.toml --run-id demo &
    python3 examples/live_telemetry.py demo [--agent 1] [--prefix P --root DIR]

--prefix and --root default to $SHOAL_IOX_PREFIX and $SHOAL_IOX_ROOT, as the supervisor's
--iox-prefix and --iox-root do; with neither it uses iceoryx2's default configuration, like a
supervisor started without them. Prints the first five samples it receives (step, t_s, agent,
mode, eta) and OK; exits 1 if none arrive within 15 s.
"""
import argparse
import ctypes
import os
import sys
import time

import iceoryx2 as iox2


class Telemetry(ctypes.Structure):
    """The layout of `shoal::Telemetry` (src/wire/mod.rs)."""
    _fields_ = [("step", ctypes.c_uint64), ("t_s", ctypes.c_double), ("agent", ctypes.c_uint32),
                ("mode", ctypes.c_uint32)] + [(f, ctypes.c_double * 3)
                for f in ("eta", "nu", "eta_ref", "tau", "w_abs_sum")]

    @staticmethod
    def type_name():
        return "shoal::Telemetry"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run_id")
    ap.add_argument("--agent", type=int, default=1)
    ap.add_argument("--prefix", default=os.environ.get("SHOAL_IOX_PREFIX") or None)
    ap.add_argument("--root", default=os.environ.get("SHOAL_IOX_ROOT") or None)
    args = ap.parse_args()
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    builder = iox2.NodeBuilder.new()
    if args.prefix or args.root:
        cfg = iox2.config.default()
        if args.prefix:
            cfg.global_cfg.prefix = iox2.FileName.new(args.prefix)
        if args.root:
            cfg.global_cfg.root_path = iox2.Path.new(args.root.rstrip("/") + "/")
        builder = builder.config(cfg)
    node = builder.create(iox2.ServiceType.Ipc)
    name = "shoal/%s/agent/%d/telemetry" % (args.run_id, args.agent)
    deadline = time.time() + 15
    while True:
        try:
            sub = (node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(Telemetry)
                   .open().subscriber_builder().create())
            break
        except Exception:
            if time.time() > deadline:
                print("no service %s" % name)
                sys.exit(1)
            time.sleep(0.05)
    got = []
    while len(got) < 5 and time.time() < deadline:
        s = sub.receive()
        if s is None:
            time.sleep(0.001)
            continue
        p = s.payload().contents
        got.append((p.step, p.t_s, p.agent, p.mode, list(p.eta)))
    for g in got:
        print(g)
    print("OK" if len(got) == 5 else "FAIL")
    sys.exit(0 if len(got) == 5 else 1)


if __name__ == "__main__":
    main()
