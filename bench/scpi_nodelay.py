"""pyvisa-py against the cycler stand-in: what Nagle's algorithm costs a 10 ms exchange.

    python bench/scpi_nodelay.py [--json] [--samples N]

A pyvisa client (pyvisa-py backend, TCPIP::host::port::SOCKET) does one step the way
instrument scripts often do, a write (the set point) then a query (the readback), against
the cycler stand-in in its own process (1 ms response time, as a device). pyvisa-py leaves
TCP_NODELAY off on a socket session, and refuses VI_ATTR_TCPIP_NODELAY there; so the write
sits in the kernel until the stand-in's delayed ACK (about 40 ms on Linux) lets the query go.
Rows: pyvisa-py as it comes, pyvisa-py with TCP_NODELAY set on its socket, and idhil's
cycler driver (one line per step, Nagle off). Prints a table, publishes
docs/figures/scpi_nodelay.json and .md (bench/figures.py).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from pathlib import Path
from typing import Any

import pyvisa
from figures import conditions, conditions_line, publish

from idhil.sim.standins.process import StandinProcess

ROOT = Path(__file__).resolve().parent.parent


def percentile(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))]


def pyvisa_steps(resource: str, samples: int, nodelay: bool) -> list[float]:
    rm = pyvisa.ResourceManager("@py")
    inst = rm.open_resource(resource, read_termination="\n", write_termination="\n",
                            timeout=2000)
    try:
        if nodelay:
            inst.visalib.sessions[inst.session].interface.setsockopt(
                socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        inst.write("SYST:REM")
        inst.write("OUTP ON")
        out = []
        for _ in range(samples):
            t0 = time.perf_counter()
            inst.write("SOUR:CURR 1.5")
            inst.query("MEAS:VOLT?")
            out.append(time.perf_counter() - t0)
            time.sleep(0.002)
        inst.write("OUTP OFF;:SYST:LOC")
        return out
    finally:
        inst.close()
        rm.close()


def driver_steps(url: str, samples: int) -> list[float]:
    import asyncio

    from idhil.bridges.devices.cycler import Cycler, CyclerConfig

    async def main() -> list[float]:
        async with Cycler(CyclerConfig(url, timeout_s=0.5)) as cy:
            await cy.remote()
            await cy.output(True)
            out = []
            for _ in range(samples):
                t0 = time.perf_counter()
                await cy.set_current(1.5)
                out.append(time.perf_counter() - t0)
                await asyncio.sleep(0.002)
            return out

    return asyncio.run(main())


def row(name: str, xs: list[float]) -> dict[str, Any]:
    return {"case": name, "samples": len(xs), "mean_ms": 1e3 * sum(xs) / len(xs),
            "p50_ms": 1e3 * percentile(xs, 50), "p99_ms": 1e3 * percentile(xs, 99)}


def markdown(data: dict) -> str:
    """The table docs/benchmarks.md shows: a write + query step in each case."""
    lines = ["| case | mean ms | p50 ms | p99 ms |", "|---|---|---|---|"]
    for r in data["rows"]:
        lines.append(f"| {r['case']} | {r['mean_ms']:.2f} | {r['p50_ms']:.2f} | "
                     f"{r['p99_ms']:.2f} |")
    lines += ["", f"{data['samples']} steps each against the cycler stand-in (1 ms response) "
              "in its own process. " + conditions_line(data)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--samples", type=int, default=200)
    args = ap.parse_args()
    # A loaded machine starts the stand-in's Python slowly: wait for it longer than tests do.
    cyc = StandinProcess("cycler", ("tcp://127.0.0.1:0",)).start(timeout_s=120)
    try:
        url = cyc.address("tcp")
        host, port = url.removeprefix("tcp://").rsplit(":", 1)
        resource = f"TCPIP::{host}::{port}::SOCKET"
        rows = [row("pyvisa-py, write + query, as it comes (Nagle on)",
                    pyvisa_steps(resource, args.samples, nodelay=False)),
                row("pyvisa-py, write + query, TCP_NODELAY set",
                    pyvisa_steps(resource, args.samples, nodelay=True)),
                row("idhil cycler driver, one line per step",
                    driver_steps(url, args.samples))]
    finally:
        cyc.stop()
    out = sys.stderr if args.json else sys.stdout
    print(f"SCPI step against the cycler stand-in (1 ms response), {args.samples} each",
          file=out)
    print(f"  {'case':52}{'mean ms':>9}{'p50 ms':>9}{'p99 ms':>9}", file=out)
    for r in rows:
        print(f"  {r['case']:52}{r['mean_ms']:9.2f}{r['p50_ms']:9.2f}{r['p99_ms']:9.2f}",
              file=out)
    result = {"rows": rows, "samples": args.samples}
    publish("scpi_nodelay", {**result, "conditions": conditions()}, markdown)
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
