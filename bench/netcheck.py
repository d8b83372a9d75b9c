"""How close `idhil netcheck` comes to a known path: two `idhil netcheck` processes on this
machine, the probing end putting an emulated delay on the probe path, through a private
mosquitto and over UDP on loopback. Per run: the measured mean one-way delay against the
emulated draws' mean (the difference is what the real loopback path adds plus the emulated
network's release error), p99, jitter, loss, and the clock offset with its error bound (the
true offset is 0: one clock).

    python bench/netcheck.py [--json] [--seconds S] [--repeat N] [--quick]

Publishes docs/figures/netcheck.json and .md (bench/figures.py).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import conditions, conditions_line, publish

from idhil.runtime.broker.mosquitto import Broker, free_port
from idhil.runtime.config.names import SIGNALS

IDHIL = [sys.executable, "-m", "idhil.runtime.cli", "netcheck"]
# (emulated delay, loss); const:0 shows what the path itself adds
SCENARIOS = (("const:0", 0.0), ("const:40", 0.0), ("gamma:mean=40,std=5", 0.05),
             ("gamma:mean=70,std=10", 0.0))


def pair(common: list[str], seconds: float, spec: str, loss: float, out: Path) -> dict:
    rx = subprocess.Popen([*IDHIL, *common, "--site", "battery", "--out", str(out), "--json"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    tx = subprocess.Popen([*IDHIL, *common, "--site", "vehicle", "--seconds", str(seconds),
                           "--emulate", spec, "--loss", str(loss), "--json"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    (p_out, p_err), (m_out, m_err) = tx.communicate(600), rx.communicate(600)
    if tx.returncode or rx.returncode:
        raise SystemExit(f"netcheck failed:\n{p_err[-2000:]}\n{m_err[-2000:]}")
    probe, got = json.loads(p_out), json.loads(m_out)
    d, c = got["delay_ms"], got["clock_offset"]
    return {"spec": spec, "loss_emulated": loss, "samples": got["samples"],
            "mean_ms": d["mean"], "emulated_mean_ms": probe["emulated"]["mean_ms"],
            "diff_ms": d["mean"] - probe["emulated"]["mean_ms"], "p99_ms": d["p99"],
            "std_ms": d["std"], "emulated_std_ms": probe["emulated"]["std_ms"],
            "lost": got["lost"], "emulated_lost": probe["emulated"]["lost"],
            "reordered": got["reordered"], "offset_ms": c["offset_ms"],
            "offset_error_ms": c["error_ms"],
            "release_late_p50_ms": probe["release"].get("release_late_p50_ms")}


def markdown(data: dict) -> str:
    """The table docs/benchmarks.md shows: measured against emulated, per plane and path."""
    lines = ["| plane | emulated | loss | measured mean ms | emulated mean ms | difference ms | "
             "p99 ms | std ms | lost / emulated | reordered | clock offset ms (bound) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["runs"]:
        lines.append(f"| {r['plane']} | `{r['spec']}` | {r['loss_emulated']:.2f} | "
                     f"{r['mean_ms']:.2f} | {r['emulated_mean_ms']:.2f} | {r['diff_ms']:+.2f} | "
                     f"{r['p99_ms']:.2f} | {r['std_ms']:.2f} | {r['lost']} / "
                     f"{r['emulated_lost']} | {r['reordered']} | {r['offset_ms']:+.3f} "
                     f"(+-{r['offset_error_ms']:.3f}) |")
    lines += ["", f"Two `idhil netcheck` processes on one machine, {data['seconds']:g} s at "
              "100 Hz each run; the true clock offset is 0. " + conditions_line(data)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true",
                    help=f"one scenario per plane ({SCENARIOS[-1][0]}), as CI runs it")
    args = ap.parse_args()
    scenarios = SCENARIOS[-1:] if args.quick else SCENARIOS
    rows = []
    with tempfile.TemporaryDirectory() as tmp, Broker() as broker:
        cfg = Path(tmp) / "udp.toml"
        ports = "\n".join(f"{s} = {free_port()}" for s in SIGNALS)
        cfg.write_text(f'[realtime]\ndata_plane = "udp"\n[realtime.udp_ports]\n{ports}\n')
        planes = {"mqtt": ["--broker", broker.url], "udp": [str(cfg)]}
        for plane, common in planes.items():
            for spec, loss in scenarios:
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    row = pair(common, args.seconds, spec, loss, Path(tmp) / "nc")
                    rows.append({"plane": plane, **row, "wall_s": time.perf_counter() - t0})
    out = sys.stderr if args.json else sys.stdout
    print(f"{'plane':5} {'emulated':22} {'loss':>5} {'mean':>7} {'emul':>7} {'diff':>6} "
          f"{'p99':>7} {'std':>5} {'lost':>9} {'reord':>5} {'offset +- err':>15}", file=out)
    for r in rows:
        print(f"{r['plane']:5} {r['spec']:22} {r['loss_emulated']:5.2f} {r['mean_ms']:7.2f} "
              f"{r['emulated_mean_ms']:7.2f} {r['diff_ms']:+6.2f} {r['p99_ms']:7.2f} "
              f"{r['std_ms']:5.2f} {r['lost']:4d}/{r['emulated_lost']:<4d} {r['reordered']:5d} "
              f"{r['offset_ms']:+7.3f}+-{r['offset_error_ms']:.3f}", file=out)
    result = {"seconds": args.seconds, "runs": rows}
    publish("netcheck", {**result, "conditions": conditions()}, markdown)
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
