"""Live view: what streaming a site's record to Foxglove costs its step loop, at 100 Hz.

The vehicle site's recorder (the one with the most channels: two coupling signals in, two
out, 17 signals, the clock, a sample arrival per inbound link and step) is driven on the
wall clock at the site's step, one case after the other:

- mcap: the MCAP file only (no live view);
- live, no client: a live view that nobody watches;
- live, client: a Foxglove WebSocket client (another process, subscribed to every channel)
  watching every step;
- live every 5, client: the same with `realtime.live_every = 5`.

"record us" is the time the step loop spends in the recorder per step (its MCAP writes and
the hand-over to the live view); "process cpu" the process's whole CPU time over wall time
(1.0 = one core), the SDK's own threads (encoding, WebSocket) included; "delivered" what the
client received.

    python bench/live.py [--json] [--seconds S]

Publishes docs/figures/live.json and .md (bench/figures.py).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import conditions, conditions_line, publish

from idhil.runtime.clocks.wall_clock import ClockConfig, FixedStepClock
from idhil.runtime.config import schema as config
from idhil.runtime.links.envelope import Envelope
from idhil.runtime.realtime.run_plan import ArmCommand
from idhil.runtime.realtime.site_recorder import SiteRecorder
from idhil.runtime.records.live_view import LiveView
from idhil.runtime.sites.case_study import build
from idhil.runtime.sites.coupling import ReceivedSample, SentSample

REPO = Path(__file__).resolve().parents[1]
CLIENT = """
import asyncio, sys
from tests.runtime.records.foxglove_client import FoxgloveClient

async def main(url, seconds):
    async with FoxgloveClient(url) as fox:
        await fox.until(lambda: bool(fox.channels), 30.0, "the channels")
        print("watching", flush=True)
        await asyncio.sleep(seconds)
        print(len(fox.received), flush=True)

asyncio.run(main(sys.argv[1], float(sys.argv[2])))
"""


def quantile(xs: list[int], q: float) -> float:
    xs = sorted(xs)
    return xs[max(0, math.ceil(q * len(xs)) - 1)] / 1e3


async def run_case(seconds: float, live: LiveView | None, watched: bool, every: int) -> dict:
    case = build(config.default())
    site = case.site("vehicle")
    arm = ArmCommand("bench", 0, {}, "", {})
    steps = round(seconds / site.dt)
    clock = FixedStepClock(ClockConfig(dt_s=site.dt), steps=steps)
    client = None
    with tempfile.TemporaryDirectory() as tmp, SiteRecorder(
            Path(tmp) / "vehicle.mcap", site, case, arm, clock, live, every) as rec:
        if watched:
            assert live is not None
            client = subprocess.Popen([sys.executable, "-c", CLIENT, live.url, str(seconds)],
                                      cwd=REPO, stdout=subprocess.PIPE, text=True)
            assert client.stdout is not None
            await asyncio.to_thread(client.stdout.readline)  # subscribed
            await asyncio.sleep(0.5)
        outputs = tuple(float(i) * 1234.5 for i in range(len(site.output_names)))
        received = [ReceivedSample(ln.name, 1.0e4, 10.0, 7, False) for ln in rec.links_in]
        spent: list[int] = []
        cpu0, wall0 = time.process_time_ns(), time.monotonic_ns()
        async for k in clock.ticks():
            sent = [SentSample(ln.name, 2.0e4 + k, k) for ln in rec.links_out]
            t0 = time.perf_counter_ns()
            rec.step(k, time.time_ns(), outputs, received, sent)
            for ln in rec.links_in:
                rec.sample(ln.name, Envelope(0, 0, 0, k, k, 0, (1.0e4,)), 70.0, "")
            spent.append(time.perf_counter_ns() - t0)
        cpu, wall = time.process_time_ns() - cpu0, time.monotonic_ns() - wall0
        rec.rec.close()
    delivered = None
    if client is not None:
        out, _ = client.communicate(timeout=60)
        delivered = int(out.split()[-1])
    stats = clock.stats()
    return {"steps": steps, "record_p50_us": quantile(spent, 0.5),
            "record_p99_us": quantile(spent, 0.99), "record_mean_us": sum(spent) / len(spent) / 1e3,
            "process_cpu_fraction": cpu / wall, "lateness_p99_us": stats.p99_us,
            "late_steps": stats.late_steps, "missed": stats.missed, "delivered": delivered}


async def bench(seconds: float) -> dict:
    cases = {"mcap": await run_case(seconds, None, False, 1)}
    with LiveView("127.0.0.1", 0, "idhil bench") as live:
        cases["live, no client"] = await run_case(seconds, live, False, 1)
        cases["live, client"] = await run_case(seconds, live, True, 1)
        cases["live every 2, client"] = await run_case(seconds, live, True, 2)
        cases["live every 5, client"] = await run_case(seconds, live, True, 5)
    return {"seconds_per_case": seconds, "cases": cases}


def markdown(data: dict) -> str:
    """The table docs/benchmarks.md shows: the recorder's cost per step in each case."""
    lines = ["| case | record p50 us | p99 us | mean us | process CPU | clock lateness p99 us | "
             "delivered |", "|---|---|---|---|---|---|---|"]
    for name, r in data["cases"].items():
        delivered = "" if r["delivered"] is None else str(r["delivered"])
        lines.append(f"| {name} | {r['record_p50_us']:.1f} | {r['record_p99_us']:.1f} | "
                     f"{r['record_mean_us']:.1f} | {r['process_cpu_fraction']:.1%} | "
                     f"{r['lateness_p99_us']:.1f} | {delivered} |")
    lines += ["", f"The vehicle site's recorder at 100 Hz, {data['seconds_per_case']:g} s per "
              "case. " + conditions_line(data)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of each case, s")
    args = ap.parse_args()
    result = asyncio.run(bench(args.seconds))
    out = sys.stderr if args.json else sys.stdout
    print(f"vehicle recorder at 100 Hz, {args.seconds:g} s per case; us per step", file=out)
    print(f"  {'case':<22} {'record p50':>10} {'p99':>8} {'mean':>8} {'process cpu':>11} "
          f"{'clock p99':>9} {'delivered':>9}", file=out)
    for name, r in result["cases"].items():
        delivered = "" if r["delivered"] is None else str(r["delivered"])
        print(f"  {name:<22} {r['record_p50_us']:10.1f} {r['record_p99_us']:8.1f} "
              f"{r['record_mean_us']:8.1f} {r['process_cpu_fraction']:11.1%} "
              f"{r['lateness_p99_us']:9.1f} {delivered:>9}", file=out)
    if args.json:
        print(json.dumps(result))
    publish("live", {**result, "conditions": conditions()}, markdown)


if __name__ == "__main__":
    main()
