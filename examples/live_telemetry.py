"""Subscribe live to one agent's shoal telemetry from Python (iceoryx2 0.10.0, default config).

    pip install iceoryx2==0.10.0
    target/release/supervisor --topology topologies/ring.toml --run-id demo &
    python3 examples/live_telemetry.py demo [agent]

Prints the first five samples it receives (step, t_s, agent, mode, eta) and OK.
"""
import ctypes, time, sys
import iceoryx2 as iox2

class Telemetry(ctypes.Structure):
    _fields_ = [("step", ctypes.c_uint64), ("t_s", ctypes.c_double), ("agent", ctypes.c_uint32),
                ("mode", ctypes.c_uint32)] + [(f, ctypes.c_double * 3)
                for f in ("eta", "nu", "eta_ref", "tau", "w_abs_sum")]
    @staticmethod
    def type_name(): return "shoal::Telemetry"

iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
agent = int(sys.argv[2]) if len(sys.argv) > 2 else 1
name = "shoal/%s/agent/%d/telemetry" % (sys.argv[1], agent)
deadline = time.time() + 15
while True:
    try:
        sub = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(Telemetry).open().subscriber_builder().create()
        break
    except Exception as e:
        if time.time() > deadline: raise
        time.sleep(0.05)
got = []
while len(got) < 5 and time.time() < deadline:
    s = sub.receive()
    if s is not None:
        p = s.payload().contents
        got.append((p.step, p.t_s, p.agent, p.mode, list(p.eta)))
    else:
        time.sleep(0.001)
for g in got: print(g)
print("OK" if len(got) == 5 else "FAIL")
