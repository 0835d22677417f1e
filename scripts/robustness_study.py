#!/usr/bin/env python3
"""The robustness study of docs/robustness.md: the paper scenario on the ring under an
imperfect channel, delay x loss x neighbour hold x seeds, each run in-process by the release
`supervisor`; prints a Markdown table and writes OUT/results.csv.

    cargo build --release
    python3 scripts/robustness_study.py --out /tmp/robustness [--jobs 2] [--duration-s 300]

(The `supervisor sweep` of the sweep issue replaces this script.)
"""
import argparse
import csv
import itertools
import json
import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DELAYS = [0.0, 0.1, 0.5, 1.0, 2.0]
LOSSES = [0.0, 0.1, 0.3, 0.5]
HOLDS = ["zoh", "model"]
SEEDS = [1, 2, 3]


def scenario_text(delay, loss, hold, seed, duration):
    text = open(os.path.join(ROOT, "scenarios", "paper.toml")).read()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration}", text, flags=re.M)
    text = re.sub(r'^neighbour_hold = .*$', f'neighbour_hold = "{hold}"', text, flags=re.M)
    text = re.sub(r"^seed = .*$", f"seed = {seed}", text, flags=re.M)
    text = re.sub(r"^telemetry_interval_s = .*$", "telemetry_interval_s = 1.0", text, flags=re.M)
    text = text.replace("[channel]\n", f"[channel]\ndelay_s = {delay}\nloss = {loss}\n", 1)
    return text


def run(point, out, duration, supervisor):
    delay, loss, hold, seed = point
    name = f"d{delay}_l{loss}_{hold}_s{seed}"
    d = os.path.join(out, name)
    os.makedirs(d, exist_ok=True)
    sfile = os.path.join(d, "scenario.toml")
    with open(sfile, "w") as f:
        f.write(scenario_text(delay, loss, hold, seed, duration))
    p = subprocess.run(
        [supervisor, "--in-process", "--quiet", "--topology",
         os.path.join(ROOT, "topologies", "ring.toml"), "--scenario", sfile, "--out", d],
        capture_output=True, text=True)
    row = {"delay_s": delay, "loss": loss, "hold": hold, "seed": seed, "exit": p.returncode}
    if p.returncode == 0:
        s = json.load(open(os.path.join(d, "summary.json")))
        ag = s["agents"]
        row.update(
            tracking_rms_max_m=max(a["tracking_rms_m"] for a in ag),
            tracking_rms_mean_m=sum(a["tracking_rms_m"] for a in ag) / len(ag),
            observer_error_max=max(a["observer_error_final"] for a in ag),
            approx_rel_rms_max=max(x for a in ag for x in a["approx_rel_rms"] if x is not None),
            lost_share=sum(l["lost"] for l in s["links"]) / max(1, sum(l["sent"] for l in s["links"])),
            stalest_age_mean_s=max((a["stalest_age_mean_s"] or 0.0) for a in ag),
            wall_s=s["wall_s"])
    else:
        row["error"] = (p.stderr.strip().splitlines() or [""])[-1]
    # Keep the summary, drop the bulky files.
    for f in ["telemetry.csv", "weights_sample.csv"]:
        try:
            os.remove(os.path.join(d, f))
        except FileNotFoundError:
            pass
    print(name, row.get("tracking_rms_max_m", row.get("error")), flush=True, file=sys.stderr)
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--duration-s", type=float, default=300.0)
    ap.add_argument("--supervisor", default=os.path.join(ROOT, "target", "release", "supervisor"))
    ap.add_argument("--table-only", action="store_true", help="print the table of OUT/results.csv")
    a = ap.parse_args()
    if a.table_only:
        rows = []
        for r in csv.DictReader(open(os.path.join(a.out, "results.csv"))):
            rows.append({k: (v if k in ("hold", "error") else (float(v) if v else None))
                         for k, v in r.items()})
        for r in rows:
            r["exit"] = int(r["exit"])
    else:
        points = [(d, l, h, s) for d, l, h in itertools.product(DELAYS, LOSSES, HOLDS)
                  for s in (SEEDS if l > 0 else SEEDS[:1])]  # no loss: nothing random
        with ThreadPoolExecutor(a.jobs) as ex:
            rows = list(ex.map(lambda p: run(p, a.out, a.duration_s, a.supervisor), points))
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with open(os.path.join(a.out, "results.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
    print("| delay (s) | loss | hold | tracking RMS, worst agent (m) | observer error (max) | approx. rel. RMS (worst) | lost | stalest age (s) | diverged |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d, l, h in itertools.product(DELAYS, LOSSES, HOLDS):
        rs = [r for r in rows if (r["delay_s"], r["loss"], r["hold"]) == (d, l, h)]
        ok = [r for r in rs if r["exit"] == 0]
        def span(k, fmt):
            if not ok:
                return "–"
            v = [r[k] for r in ok]
            lo, hi = fmt.format(min(v)), fmt.format(max(v))
            return lo if lo == hi else f"{lo}–{hi}"
        print(f"| {d} | {l} | {h} | {span('tracking_rms_max_m', '{:.3g}')} | "
              f"{span('observer_error_max', '{:.2g}')} | {span('approx_rel_rms_max', '{:.2f}')} | "
              f"{span('lost_share', '{:.2f}')} | {span('stalest_age_mean_s', '{:.2f}')} | "
              f"{len(rs) - len(ok)} of {len(rs)} |")


if __name__ == "__main__":
    main()
