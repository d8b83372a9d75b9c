"""MQTT link round trip: idhil envelopes through mosquitto against a raw aiomqtt ping-pong.

An echo process subscribes to a ping topic and publishes what it gets on a pong topic; the
measuring process sends one message at a time and times the round trip. Raw: plain bytes
through aiomqtt clients. idhil: an encoded sample envelope, decoded and checked at the echo
and re-encoded (what a site does with a coupling sample), through idhil's own client
factory (TCP_NODELAY, QoS 0). Both in the same run, against the same private broker.
Optionally the echo process runs idhil's 100 Hz clock meanwhile (--with-clock), as a site's
event loop does.

    python bench/link.py [--json] [--count N] [--with-clock]

Publishes docs/figures/link.json and .md (bench/figures.py).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import sys
import time

import aiomqtt
import numpy as np
from figures import conditions, conditions_line, publish

from idhil.runtime.broker.client import make_client
from idhil.runtime.broker.mosquitto import Broker
from idhil.runtime.config.broker_url import broker_address
from idhil.runtime.links.envelope import Envelope, decode, encode


def echo(url: str, kind: str, with_clock: bool, ready: mp.Event) -> None:
    async def main() -> None:
        host, port, _ = broker_address(url)
        client = (make_client(url, f"echo-{kind}") if kind == "idhil"
                  else aiomqtt.Client(host, port, identifier=f"echo-{kind}"))
        async with client:
            await client.subscribe(f"bench/{kind}/ping")
            clock_task = None
            if with_clock:
                from idhil.runtime.clocks.wall_clock import ClockConfig, FixedStepClock

                async def tick() -> None:
                    async for _k in FixedStepClock(ClockConfig(dt_s=0.01, spin_s=0.0005)).ticks():
                        pass

                clock_task = asyncio.create_task(tick())
            ready.set()
            async for msg in client.messages:
                data = msg.payload
                if kind == "idhil":
                    env = decode(data)
                    data = encode(Envelope(env.campaign, env.iteration, env.signal, env.seq,
                                           env.step, time.time_ns(), env.values))
                await client.publish(f"bench/{kind}/pong", data)
            if clock_task:
                clock_task.cancel()

    asyncio.run(main())


async def measure(url: str, kind: str, count: int) -> np.ndarray:
    host, port, _ = broker_address(url)
    client = (make_client(url, f"meas-{kind}") if kind == "idhil"
              else aiomqtt.Client(host, port, identifier=f"meas-{kind}"))
    rtts = []
    async with client:
        await client.subscribe(f"bench/{kind}/pong")
        it = client.messages.__aiter__()
        for i in range(count + 50):
            if kind == "idhil":
                payload = encode(Envelope(1, 0, 2, i, i, time.time_ns(), (1.0, 2.0)))
            else:
                payload = i.to_bytes(8, "little") + bytes(48)
            t0 = time.perf_counter_ns()
            await client.publish(f"bench/{kind}/ping", payload)
            msg = await asyncio.wait_for(it.__anext__(), 2.0)
            t1 = time.perf_counter_ns()
            if kind == "idhil":
                decode(msg.payload)
            if i >= 50:  # warm-up
                rtts.append((t1 - t0) / 1e3)
            await asyncio.sleep(0.002)
    return np.array(rtts)


def markdown(data: dict) -> str:
    """The table docs/benchmarks.md shows: round trips of raw aiomqtt and idhil's link."""
    lines = ["| path | round trip p50 us | p99 us | max us |", "|---|---|---|---|"]
    for kind, r in data["detail"].items():
        lines.append(f"| {kind} | {r['p50_us']:.0f} | {r['p99_us']:.0f} | {r['max_us']:.0f} |")
    clock = " while the echo runs the 100 Hz clock" if data["with_clock"] else ""
    lines += ["", f"{data['count']} messages each through one private mosquitto{clock}; "
              f"idhil/raw at p99: {data['ratio_p99']:.2f}. " + conditions_line(data)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--with-clock", action="store_true")
    args = ap.parse_args()
    out: dict[str, dict[str, float]] = {}
    with Broker() as broker:
        for kind in ("raw", "idhil"):
            ready = mp.Event()
            p = mp.Process(target=echo, args=(broker.url, kind, args.with_clock, ready))
            p.start()
            ready.wait(10)
            rtt = asyncio.run(measure(broker.url, kind, args.count))
            p.terminate()
            p.join()
            out[kind] = {"p50_us": float(np.percentile(rtt, 50)),
                         "p99_us": float(np.percentile(rtt, 99)),
                         "max_us": float(rtt.max()),
                         "messages_per_s": float(2e6 / (rtt.mean() + 2000.0))}
    result = {"idhil_p99_us": out["idhil"]["p99_us"], "raw_p99_us": out["raw"]["p99_us"],
              "idhil_p50_us": out["idhil"]["p50_us"], "raw_p50_us": out["raw"]["p50_us"],
              "ratio_p99": out["idhil"]["p99_us"] / out["raw"]["p99_us"], "detail": out,
              "with_clock": args.with_clock}
    s = sys.stderr if args.json else sys.stdout
    print(f"round trip through mosquitto, {args.count} messages each"
          f"{' (echo runs the 100 Hz clock)' if args.with_clock else ''}", file=s)
    for kind, r in out.items():
        print(f"  {kind:<6} p50 {r['p50_us']:7.0f} us  p99 {r['p99_us']:7.0f} us  "
              f"max {r['max_us']:7.0f} us", file=s)
    print(f"  idhil/raw p99: {result['ratio_p99']:.2f}", file=s)
    if args.json:
        print(json.dumps(result))
    publish("link", {**result, "count": args.count, "conditions": conditions()}, markdown)


if __name__ == "__main__":
    main()
