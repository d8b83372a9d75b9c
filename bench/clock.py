"""Wall clock: step lateness and CPU share of idhil's clock against a plain asyncio.sleep loop.

At 100 Hz and 1 kHz, in the same run and one after the other (never in parallel, so neither
steals the other's core), with a trivial step body:

- idhil: runtime.clocks.wall_clock.FixedStepClock with its default timer (timerfd where available);
- idhil-call_at: the same clock on asyncio's own timer (loop.call_at), for comparison;
- asyncio: a deadline-based loop, ``await asyncio.sleep(deadline - now)`` for each absolute
  deadline, with no spin.

Lateness is the instant a step began minus its deadline. CPU share is the loop thread's CPU
time over wall time (1.0 = one core), measured the same way for every loop; for idhil the
clock's own figure (spin and bookkeeping only) is reported too. ">=dt late" counts steps that
began a whole step or more after their deadline: idhil skips those (its missed steps, left out
of its lateness figures), the plain loop runs them late (and they are in its figures). The
last line measures how often the machine itself keeps a process off the CPU; no clock can do
better than that.

    python bench/clock.py [--json] [--seconds S]

Publishes docs/figures/clock.json and .md (bench/figures.py).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time

from figures import conditions, conditions_line, publish

from idhil.runtime.clocks.wall_clock import ClockConfig, FixedStepClock

RATES_HZ = (100, 1000)


def summary(lateness_ns: list[int], dt_ns: int, cpu_ns: int, wall_ns: int) -> dict:
    lat = sorted(lateness_ns)
    n = len(lat)

    def q(p: float) -> float:
        return lat[max(0, math.ceil(p * n) - 1)] / 1e3

    return {
        "steps": n,
        "missed": 0,  # the plain loop never skips: after a stall it runs the overdue steps late
        "late_by_dt_or_more": sum(x >= dt_ns for x in lat),
        "p50_us": q(0.50),
        "p99_us": q(0.99),
        "max_us": lat[-1] / 1e3,
        "mean_us": sum(lat) / n / 1e3,
        "thread_cpu_fraction": cpu_ns / wall_ns,
    }


async def run_idhil(dt_s: float, steps: int, timer: str) -> dict:
    clock = FixedStepClock(ClockConfig(dt_s=dt_s, timer=timer), steps=steps)
    cpu0, wall0 = time.thread_time_ns(), time.monotonic_ns()
    async for _k in clock.ticks():
        pass
    cpu_ns, wall_ns = time.thread_time_ns() - cpu0, time.monotonic_ns() - wall0
    st = clock.stats()
    # Rebuild the same summary the plain loop gets, from the clock's own figures.
    out = {
        "steps": st.steps,
        "missed": st.missed,
        # Skipped steps are the clock's way of being a whole step late.
        "late_by_dt_or_more": st.missed,
        "p50_us": st.p50_us,
        "p99_us": st.p99_us,
        "max_us": st.max_us,
        "mean_us": st.mean_us,
        "thread_cpu_fraction": cpu_ns / wall_ns,
        "cpu_fraction": st.cpu_fraction,
        "timer": st.timer,
        "final_spin_us": st.spin_us,
    }
    return out


async def run_plain(dt_s: float, steps: int) -> dict:
    dt_ns = round(dt_s * 1e9)
    lateness: list[int] = []
    cpu0 = time.thread_time_ns()
    t0 = time.monotonic_ns()
    for k in range(steps):
        deadline = t0 + k * dt_ns
        await asyncio.sleep(max(0.0, (deadline - time.monotonic_ns()) / 1e9))
        lateness.append(time.monotonic_ns() - deadline)
    cpu_ns, wall_ns = time.thread_time_ns() - cpu0, time.monotonic_ns() - t0
    return summary(lateness, dt_ns, cpu_ns, wall_ns)


def machine_stalls(seconds: float = 1.0) -> dict:
    """How often this process is kept off the CPU, busy and sleeping, over ``seconds`` each.

    First busy-reads the clock and counts gaps between consecutive reads (pre-emption by other
    processes or, in a VM, by the host); then measures how late plain ``time.sleep(8 ms)`` calls
    wake (in a VM an idle vCPU may wait for the host to run it again). No loop can be on time
    through these, so they bound the tail any clock can reach here; reported so the figures
    can be read in context.
    """
    mono = time.monotonic_ns
    end = mono() + round(seconds * 1e9)
    last, gaps = mono(), []
    while last < end:
        now = mono()
        if now - last > 100_000:
            gaps.append(now - last)
        last = now
    overshoot = []
    for _ in range(max(1, round(seconds / 0.008))):
        t = mono()
        time.sleep(0.008)
        overshoot.append(mono() - t - 8_000_000)
    overshoot.sort()
    return {
        "seconds": seconds,
        "busy_gaps_over_100us": len(gaps),
        "busy_gaps_over_1ms": sum(g > 1_000_000 for g in gaps),
        "busy_max_gap_us": max(gaps, default=0) / 1e3,
        "sleep_overshoot_p50_us": overshoot[len(overshoot) // 2] / 1e3,
        "sleep_overshoot_p99_us": overshoot[math.ceil(0.99 * len(overshoot)) - 1] / 1e3,
        "sleep_overshoot_max_us": overshoot[-1] / 1e3,
    }


async def bench(seconds: float) -> dict:
    stalls = machine_stalls()
    per_rate: dict[str, dict] = {}
    for hz in RATES_HZ:
        dt_s = 1.0 / hz
        steps = max(1, round(seconds * hz))
        per_rate[f"{hz}Hz"] = {
            "idhil": await run_idhil(dt_s, steps, "auto"),
            "idhil-call_at": await run_idhil(dt_s, steps, "call_at"),
            "asyncio": await run_plain(dt_s, steps),
        }
    r100 = per_rate["100Hz"]
    return {
        "idhil_p99_us": r100["idhil"]["p99_us"],
        "asyncio_p99_us": r100["asyncio"]["p99_us"],
        "idhil_cpu_fraction": r100["idhil"]["cpu_fraction"],
        "seconds_per_case": seconds,
        "rates": per_rate,
        "machine_stalls": stalls,
    }


def markdown(data: dict) -> str:
    """The table docs/benchmarks.md shows: lateness and CPU of each loop at each rate."""
    lines = ["| rate | loop | timer | lateness p50 us | p99 us | max us | >= dt late | "
             "thread CPU | clock's own CPU |", "|---|---|---|---|---|---|---|---|---|"]
    for rate, loops in data["rates"].items():
        for name, r in loops.items():
            own = f"{r['cpu_fraction']:.1%}" if "cpu_fraction" in r else ""
            lines.append(f"| {rate} | {name} | {r.get('timer', 'sleep')} | {r['p50_us']:.1f} | "
                         f"{r['p99_us']:.1f} | {r['max_us']:.1f} | {r['late_by_dt_or_more']} | "
                         f"{r['thread_cpu_fraction']:.1%} | {own} |")
    ms = data["machine_stalls"]
    lines += ["", f"{data['seconds_per_case']:g} s per case. The machine itself: a "
              f"{ms['seconds']:g} s busy loop was kept off the CPU {ms['busy_gaps_over_100us']} "
              f"times for more than 100 us ({ms['busy_gaps_over_1ms']} for more than 1 ms, "
              f"longest {ms['busy_max_gap_us']:.0f} us); `time.sleep(8 ms)` overshot by "
              f"{ms['sleep_overshoot_p99_us']:.0f} us at p99. " + conditions_line(data)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of each case, s")
    args = ap.parse_args()
    result = asyncio.run(bench(args.seconds))
    out = sys.stderr if args.json else sys.stdout
    print(f"wall clock, {args.seconds:g} s per case; lateness in us, CPU as share of one core",
          file=out)
    print(f"  {'rate':>6} {'loop':<14} {'timer':<8} {'p50':>8} {'p99':>8} {'max':>9} "
          f"{'>=dt late':>9} {'cpu':>6} {'clock cpu':>9}", file=out)
    for rate, loops in result["rates"].items():
        for name, r in loops.items():
            clock_cpu = f"{r['cpu_fraction']:9.1%}" if "cpu_fraction" in r else f"{'':>9}"
            print(f"  {rate:>6} {name:<14} {r.get('timer', 'sleep'):<8} {r['p50_us']:8.1f} "
                  f"{r['p99_us']:8.1f} {r['max_us']:9.1f} {r['late_by_dt_or_more']:9d} "
                  f"{r['thread_cpu_fraction']:6.1%} {clock_cpu}", file=out)
    ms = result["machine_stalls"]
    print(f"  machine: a {ms['seconds']:g} s busy loop was kept off the CPU "
          f"{ms['busy_gaps_over_100us']} times > 100 us, {ms['busy_gaps_over_1ms']} > 1 ms, "
          f"longest {ms['busy_max_gap_us']:.0f} us; time.sleep(8 ms) overshoot p50 "
          f"{ms['sleep_overshoot_p50_us']:.0f} us, p99 {ms['sleep_overshoot_p99_us']:.0f} us, "
          f"max {ms['sleep_overshoot_max_us']:.0f} us", file=out)
    if args.json:
        print(json.dumps(result))
    publish("clock", {**result, "conditions": conditions()}, markdown)


if __name__ == "__main__":
    main()
