"""Bridges: set point-to-readback round trips over each transport, beside the raw transport.

    python bench/bridges.py [--json] [--samples N] [--seconds S] [--timeout-ms MS]

Round trips (p50/p99), each next to the same transport's bare round trip in the same run:
  tcp             cycler driver, SCPI over TCP (set point + readback line)   | asyncio TCP echo
  serial          cycler driver, SCPI over a pseudo-terminal                 | pty echo
  can_virtual     dyno fast loop on a python-can virtual bus (one process)   | python-can asyncio
                                                                             ping-pong (and the
                                                                             blocking, threaded one)
  can_socketcand  dyno fast loop over socketcand (TCP)                       | socketcand echo
The stand-ins and echo servers run in their own processes (the virtual bus cannot leave
one), with zero reply delay, so the figures are the bridges' own cost. Then a sustained
exchange at 100 Hz (cycler over TCP and dyno over socketcand, each step against absolute
deadlines) for --seconds (default 600, the README figure), counting missed exchanges: not
answered before the next step was due; beside it, a bare 100 Hz timer in another process
over the same window shows how many steps the machine itself made late. Goal: p99 <= 1 ms
and within 2x of raw, zero missed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TextIO

import can

from idhil.bridges.devices.cycler import Cycler, CyclerConfig
from idhil.bridges.devices.dyno import RPM, Dyno, DynoConfig
from idhil.bridges.errors import BridgeError
from idhil.bridges.transports.can import connect_can
from idhil.bridges.transports.can_hub import CanHub
from idhil.bridges.transports.socketcand_server import SocketcandServer
from idhil.bridges.transports.stream import connect_stream
from idhil.sim.standins.dyno_device import DynoDeviceConfig
from idhil.sim.standins.serve import StandinOptions, start_standin

ROOT = Path(__file__).resolve().parent.parent
STEP_S = 0.01
SCPI_LINE = b":SOUR:CURR +1.000000E+01;:SYST:ERR?;:MEAS:VOLT?;:MEAS:CURR?;:OUTP?\n"


def percentile(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))]


def summary(rtts: list[float], raw: list[float], **extra: list[float]) -> dict[str, float]:
    out = {"p50_us": percentile(rtts, 50) * 1e6, "p99_us": percentile(rtts, 99) * 1e6,
           "max_us": max(rtts) * 1e6, "raw_p50_us": percentile(raw, 50) * 1e6,
           "raw_p99_us": percentile(raw, 99) * 1e6, "samples": len(rtts)}
    out["p99_over_raw"] = out["p99_us"] / out["raw_p99_us"]
    for name, xs in extra.items():
        out[f"{name}_p50_us"] = percentile(xs, 50) * 1e6
        out[f"{name}_p99_us"] = percentile(xs, 99) * 1e6
    return out


async def timed(n: int, once: Callable[[], Awaitable[object]]) -> list[float]:
    for _ in range(min(50, n)):  # warm up: connections, caches, the first GC
        await once()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        await once()
        out.append(time.perf_counter() - t0)
        await asyncio.sleep(0)
    return out


# -- processes -----------------------------------------------------------------------------
def spawn(args: list[str]) -> tuple[subprocess.Popen[str], list[str]]:
    """Start a helper process; returns it and the lines it printed up to `ready`."""
    p = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    lines = []
    assert p.stdout is not None
    while line := p.stdout.readline():
        if line.startswith("ready"):
            return p, lines
        lines.append(line.split())
    raise RuntimeError(f"{' '.join(args)} exited before it was ready")


def standin(kind: str, listen: list[str]) -> tuple[subprocess.Popen[str], list[str]]:
    args = ["-m", "idhil.sim.standins", kind, "--reply-delay-ms", "0", "--can-delay-ms", "0"]
    for url in listen:
        args += ["--listen", url]
    p, lines = spawn(args)
    return p, [addr for _, _, addr in lines]


def stop(p: subprocess.Popen[str]) -> None:
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=5)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


# -- the raw echo servers (run with --echo-server, in their own process) -------------------
async def echo_servers() -> None:
    async def tcp_echo(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, asyncio.IncompleteReadError):
            while True:
                w.write(await r.readuntil(b"\n"))

    srv = await asyncio.start_server(tcp_echo, "127.0.0.1", 0)
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    loop = asyncio.get_running_loop()

    def pty_echo() -> None:
        with contextlib.suppress(BlockingIOError):
            os.write(master, os.read(master, 4096))

    loop.add_reader(master, pty_echo)
    hub = CanHub("can0")
    node = hub.attach("echo", lambda m: node.send(can.Message(
        arbitration_id=m.arbitration_id + 1, data=m.data, is_extended_id=False)))
    scd = await SocketcandServer({"can0": hub}).start()
    print(f"tcp tcp://127.0.0.1:{srv.sockets[0].getsockname()[1]}")
    print(f"serial serial://{os.ttyname(slave)}")
    print(f"socketcand {scd.client_url('can0')}")
    print("ready", flush=True)
    stop_ev = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop_ev.set)
    await stop_ev.wait()
    await scd.close()
    srv.close()


# -- raw round trips ------------------------------------------------------------------------
async def raw_stream(url: str, n: int) -> list[float]:
    s = await connect_stream(url)

    async def once() -> None:
        await s.write(SCPI_LINE)
        await s.read_until(b"\n", 1.0)

    try:
        return await timed(n, once)
    finally:
        await s.close()


async def raw_socketcand(url: str, n: int) -> list[float]:
    ch = await connect_can(url)
    await asyncio.sleep(0.1)  # past the server's handshake grace
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)

    async def once() -> None:
        await ch.send(msg)
        await ch.recv(1.0)

    try:
        return await timed(n, once)
    finally:
        await ch.close()


async def raw_virtual(n: int) -> list[float]:
    """python-can's own asyncio API (Notifier + AsyncBufferedReader): a ping-pong between
    two nodes of a virtual bus, the echo on the same event loop, as the stand-in is."""
    loop = asyncio.get_running_loop()
    a = can.Bus(interface="virtual", channel="bench-raw-async")
    b = can.Bus(interface="virtual", channel="bench-raw-async")
    ra, rb = can.AsyncBufferedReader(), can.AsyncBufferedReader()
    na = can.Notifier(a, [ra], timeout=0.05, loop=loop)
    nb = can.Notifier(b, [rb], timeout=0.05, loop=loop)

    async def echo() -> None:
        while True:
            b.send(await rb.get_message())

    task = asyncio.create_task(echo())
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)

    async def once() -> None:
        a.send(msg)
        async with asyncio.timeout(1.0):
            await ra.get_message()

    try:
        return await timed(n, once)
    finally:
        task.cancel()
        for notifier, bus in ((na, a), (nb, b)):
            notifier.stop()
            bus.shutdown()


def raw_virtual_blocking(n: int) -> list[float]:
    """python-can's blocking API: a ping-pong between two threads on a virtual bus."""
    a = can.Bus(interface="virtual", channel="bench-raw")
    b = can.Bus(interface="virtual", channel="bench-raw")
    done = threading.Event()

    def echo() -> None:
        while not done.is_set():
            m = b.recv(0.05)
            if m is not None:
                b.send(m)

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    out = []
    try:
        for i in range(n + 50):
            t0 = time.perf_counter()
            a.send(msg)
            if a.recv(1.0) is None:
                raise RuntimeError("virtual echo lost a frame")
            if i >= 50:
                out.append(time.perf_counter() - t0)
    finally:
        done.set()
        t.join()
        a.shutdown()
        b.shutdown()
    return out


# -- bridged round trips ----------------------------------------------------------------------
async def armed_cycler(url: str, timeout_s: float) -> Cycler:
    cy = Cycler(CyclerConfig(url, timeout_s=timeout_s))
    await cy.connect()
    await cy.remote()
    await cy.output(True)
    return cy


async def armed_dyno(ak_url: str, can_url: str, timeout_s: float) -> Dyno:
    d = Dyno(DynoConfig(ak_url, can_url, can_timeout_s=timeout_s))
    await d.connect()
    await d.remote()
    await d.start()
    return d


async def cycler_rtts(url: str, n: int, timeout_s: float) -> list[float]:
    cy = await armed_cycler(url, timeout_s)
    try:
        k = 0

        async def once() -> None:
            nonlocal k
            k += 1
            await cy.set_current(10.0 + (k % 10))

        return await timed(n, once)
    finally:
        await cy.close()


async def dyno_rtts(d: Dyno, n: int) -> list[float]:
    return await timed(n, lambda: d.step(900 * RPM, 200.0))


async def can_virtual_rtts(n: int, timeout_s: float) -> list[float]:
    opts = StandinOptions(stream_delay_s=0.0, can_delay_s=0.0,
                          dyno=DynoDeviceConfig(start_time_s=0.05))
    async with await start_standin("dyno", ["tcp://127.0.0.1:0", "can://virtual/bench-dyno"],
                                   opts) as s:
        d = await armed_dyno(s.address("stream"), "can://virtual/bench-dyno", timeout_s)
        try:
            return await dyno_rtts(d, n)
        finally:
            await d.close()


async def socketcand_rtts(ak_url: str, can_url: str, n: int, timeout_s: float) -> list[float]:
    d = await armed_dyno(ak_url, can_url, timeout_s)
    try:
        return await dyno_rtts(d, n)
    finally:
        await d.close()


# -- sustained 100 Hz -------------------------------------------------------------------------
async def timer_probe(seconds: float) -> dict:
    """A bare 100 Hz timer in its own process, over the same window: how often the machine
    itself (scheduling, other load) made a step late, with no exchange at all."""
    t0 = time.monotonic() + 0.05
    late = 0
    worst = 0.0
    for k in range(int(seconds / STEP_S)):
        due = t0 + k * STEP_S
        delay = due - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        lateness = time.monotonic() - due
        worst = max(worst, lateness)
        late += lateness > STEP_S
    return {"late_steps": late, "max_lateness_us": worst * 1e6}


async def sustained(cycler_url: str, ak_url: str, can_url: str, seconds: float,
                    timeout_s: float) -> dict:
    cy = await armed_cycler(cycler_url, timeout_s)
    dy = await armed_dyno(ak_url, can_url, timeout_s)
    probe = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--timer-probe",
                              str(seconds)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    durations: list[float] = []
    missed = errors = rearmed = 0
    first_errors: list[str] = []
    steps = int(seconds / STEP_S)
    t_start = time.monotonic() + 0.05
    lateness_max = 0.0
    for k in range(steps):
        due = t_start + k * STEP_S
        delay = due - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        lateness_max = max(lateness_max, time.monotonic() - due)
        t0 = time.perf_counter()
        phase = 2 * math.pi * k * STEP_S / 5.0
        results = await asyncio.gather(
            cy.set_current(20.0 * math.sin(phase)),
            dy.step((900 + 100 * math.sin(phase)) * RPM, 200.0),
            return_exceptions=True,
        )
        dt = time.perf_counter() - t0
        durations.append(dt)
        failed = [r for r in results if isinstance(r, BaseException)]
        if failed or time.monotonic() > due + STEP_S:
            missed += 1
        if failed:
            errors += 1
            if len(first_errors) < 3:
                first_errors += [str(e) for e in failed]
            rearmed += 1
            await rearm(cy, dy)
    await cy.close()
    await dy.close()
    out, _ = probe.communicate(timeout=seconds + 120)  # its start-up, on a loaded host
    return {"seconds": seconds, "rate_hz": 1 / STEP_S, "exchanges": steps, "missed": missed,
            "machine_probe": json.loads(out),
            "errors": errors, "rearmed": rearmed,
            "p50_us": percentile(durations, 50) * 1e6, "p99_us": percentile(durations, 99) * 1e6,
            "max_us": max(durations) * 1e6, "max_lateness_us": lateness_max * 1e6,
            "first_errors": first_errors}


async def rearm(cy: Cycler, dy: Dyno) -> None:
    """After a fault the drivers sit in their safe state; bring both back for the next step."""
    with contextlib.suppress(BridgeError):
        if cy.fault is not None:
            cy.reset_fault()
            await cy.remote()
            await cy.output(True)
    with contextlib.suppress(BridgeError):
        if dy.fault is not None:
            dy.reset_fault()
            await dy.remote()
            await dy.start()


# -- main -------------------------------------------------------------------------------------
def print_row(name: str, r: dict[str, float], out: TextIO) -> None:
    """One transport's row, printed as soon as it is measured (a later leg that fails must
    not lose it)."""
    print(f"  {name:<15}{r['p50_us']:8.0f}{r['p99_us']:8.0f}{r['max_us']:9.0f}"
          f"{r['raw_p50_us']:9.0f}{r['raw_p99_us']:9.0f}{r['p99_over_raw']:9.2f}",
          file=out, flush=True)


def print_sustained(s: dict, out: TextIO) -> None:
    print(f"  sustained {s['rate_hz']:.0f} Hz for {s['seconds']:g} s (cycler TCP + dyno "
          f"socketcand): {s['exchanges']} steps, {s['missed']} missed, {s['errors']} errors, "
          f"step p50 {s['p50_us']:.0f} us, p99 {s['p99_us']:.0f} us, max {s['max_us']:.0f} us, "
          f"max lateness {s['max_lateness_us']:.0f} us", file=out)
    m = s["machine_probe"]
    print(f"  a bare 100 Hz timer in another process, same window: {m['late_steps']} steps "
          f"late by more than a step, max lateness {m['max_lateness_us']:.0f} us", file=out)
    for e in s["first_errors"]:
        print(f"    error: {e}", file=out)
    out.flush()


async def measure(samples: int, seconds: float, timeout_s: float, out: TextIO) -> dict:
    echo, echo_lines = spawn([str(Path(__file__).resolve()), "--echo-server"])
    raw = {name: url for name, url in echo_lines}
    cyc, (cyc_tcp, cyc_pty) = standin("cycler", ["tcp://127.0.0.1:0", "serial+pty://"])
    dyn, (dyn_tcp, dyn_can) = standin("dyno", ["tcp://127.0.0.1:0",
                                               "can+socketcand://127.0.0.1:0"])
    print(f"bridges: set point-to-readback round trips, {samples} each (us)", file=out)
    print(f"  {'link':<15}{'p50':>8}{'p99':>8}{'max':>9}{'raw p50':>9}{'raw p99':>9}"
          f"{'p99/raw':>9}", file=out, flush=True)
    legs: list[tuple[str, Callable[[], Awaitable[dict[str, float]]]]] = [
        ("tcp", lambda: legs_summary(lambda: cycler_rtts(cyc_tcp, samples, timeout_s),
                                     lambda: raw_stream(raw["tcp"], samples))),
        ("serial", lambda: legs_summary(
            lambda: cycler_rtts(f"serial://{cyc_pty}", samples, timeout_s),
            lambda: raw_stream(raw["serial"], samples))),
        ("can_virtual", lambda: can_virtual_leg(samples, timeout_s)),
        ("can_socketcand", lambda: legs_summary(
            lambda: socketcand_rtts(dyn_tcp, dyn_can, samples, timeout_s),
            lambda: raw_socketcand(raw["socketcand"], samples))),
    ]
    result: dict = {}
    try:
        for name, leg in legs:
            result[name] = await leg()
            print_row(name, result[name], out)
        result["sustained"] = await sustained(cyc_tcp, dyn_tcp, dyn_can, seconds, timeout_s)
        print_sustained(result["sustained"], out)
    finally:
        for p in (echo, cyc, dyn):
            stop(p)
    return result


async def legs_summary(bridged: Callable[[], Awaitable[list[float]]],
                       raw: Callable[[], Awaitable[list[float]]]) -> dict[str, float]:
    """Bridged first, then raw, one after the other (never side by side)."""
    rtts = await bridged()
    return summary(rtts, await raw())


async def can_virtual_leg(samples: int, timeout_s: float) -> dict[str, float]:
    rtts = await can_virtual_rtts(samples, timeout_s)
    raw = await raw_virtual(samples)
    return summary(rtts, raw, raw_blocking=raw_virtual_blocking(samples))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--samples", type=int, default=2000, help="round trips per transport")
    ap.add_argument("--seconds", type=float, default=600.0, help="sustained 100 Hz duration")
    ap.add_argument("--timeout-ms", type=float, default=50.0,
                    help="a driver exchange not answered within this is an error")
    ap.add_argument("--echo-server", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--timer-probe", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo_server:
        asyncio.run(echo_servers())
        return
    if args.timer_probe is not None:
        print(json.dumps(asyncio.run(timer_probe(args.timer_probe))))
        return
    result = asyncio.run(measure(args.samples, args.seconds, args.timeout_ms / 1e3,
                                 sys.stderr if args.json else sys.stdout))
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
