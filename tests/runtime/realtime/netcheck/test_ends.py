"""The two ends of a netcheck in one event loop over real UDP sockets on loopback: the probe
run, its emulated network, the clock exchange and the closing handshake; a malformed or
foreign datagram counted, never fatal; an end whose peer never comes gives up, naming it."""

import asyncio
import contextlib
import socket
from dataclasses import replace

import numpy as np
import pytest

from idhil.runtime.broker.mosquitto import free_port
from idhil.runtime.links.udp_plane import UdpPlane
from idhil.runtime.realtime.netcheck.ends import MeasureEnd, NetcheckError, ProbeEnd, ProbePlan
from idhil.runtime.realtime.netcheck.trace import table
from idhil.runtime.realtime.netcheck.wire import Wire

WIRE = Wire.of("lab", "P_batt_des")
STEPS = 25


def udp_ports() -> dict[str, int]:
    return {"P_batt_des": free_port(), "P_batt": free_port()}


async def netcheck(plan: ProbePlan, ports: dict[str, int], inject: bytes = b""):
    tx, rx = UdpPlane(ports), UdpPlane(ports)
    await tx.open(["P_batt"])
    await rx.open(["P_batt_des"])
    try:
        measuring = asyncio.create_task(
            MeasureEnd(rx, WIRE, "P_batt", "vehicle", wait_s=5.0, linger_s=0.05).run())
        if inject:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(inject, ("127.0.0.1", ports["P_batt_des"]))
        probed = await ProbeEnd(tx, WIRE, plan).run()
        return probed, await measuring
    finally:
        tx.close()
        rx.close()


def test_the_measured_delay_is_the_emulated_one_and_exactly_the_emulated_losses(run):
    lost = np.zeros(STEPS, bool)
    lost[[3, 17]] = True
    plan = ProbePlan("P_batt_des", "P_batt", "battery", STEPS, 0.01,
                     delay_ms=np.full(STEPS, 20.0), lost=lost, wait_s=5.0, pings=8)
    probed, m = run(netcheck(plan, udp_ports()))
    s = m.summary()
    assert probed.end.sent == STEPS and probed.end.emulated_lost == 2
    assert list(np.flatnonzero(m.lost)) == [3, 17]
    # one event loop for both ends on a loaded machine: a loose bound (the 1 ms one is
    # measured between two processes, test_two_sites)
    assert abs(s["delay_ms"]["mean"] - 20.0) < 3.0
    assert s["clock_offset"]["error_ms"] < 5.0  # one host: half a loopback round trip
    assert abs(s["clock_offset"]["offset_ms"]) <= s["clock_offset"]["error_ms"] + 0.05
    a = probed.ack  # the probing end hears what was measured
    assert (a.received, a.lost, a.reordered) == (STEPS - 2, 2, s["reordered"])
    assert a.mean_ms == pytest.approx(s["delay_ms"]["mean"])


def test_a_malformed_datagram_is_counted_and_the_run_goes_on(run):
    plan = ProbePlan("P_batt_des", "P_batt", "battery", 10, 0.01, wait_s=5.0, pings=4)
    probed, m = run(netcheck(plan, udp_ports(), inject=b"IH\x01garbage"))
    assert m.rejected == 1 and m.summary()["lost"] == 0
    assert probed.ack.received == 10


def test_a_probing_end_started_again_begins_a_fresh_run_at_the_measuring_end(run):
    ports = udp_ports()

    async def restarted():
        tx, rx = UdpPlane(ports), UdpPlane(ports)
        await tx.open(["P_batt"])
        await rx.open(["P_batt_des"])
        try:
            measure = MeasureEnd(rx, WIRE, "P_batt", "vehicle", wait_s=5.0, linger_s=0.05)
            measuring = asyncio.create_task(measure.run())
            first = ProbePlan("P_batt_des", "P_batt", "battery", 100, 0.01,
                              delay_ms=np.full(100, 30.0), lost=np.zeros(100, bool), pings=4)
            stopped = asyncio.create_task(
                ProbeEnd(tx, replace(WIRE, session=1), first).run())
            await asyncio.sleep(0.3)  # some probes out, more held by its emulated network
            stopped.cancel()  # as Ctrl-C would (its emulated network still lets go)
            with contextlib.suppress(asyncio.CancelledError):
                await stopped
            again = ProbePlan("P_batt_des", "P_batt", "battery", 15, 0.01, pings=4)
            probed = await ProbeEnd(tx, replace(WIRE, session=2), again).run()
            return probed, await measuring, measure.drops.as_dict()
        finally:
            tx.close()
            rx.close()

    probed, m, drops = run(restarted())
    s = m.summary()
    assert s["samples"] == 15 and s["lost"] == 0 and s["reordered"] == 0
    assert drops.get("session", 0) > 0  # the first run's late probes, dropped
    assert probed.ack.received == 15


def test_the_probing_end_gives_up_on_a_receiver_that_never_answers(run):
    async def alone():
        tx = UdpPlane(udp_ports())
        await tx.open(["P_batt"])
        try:
            plan = ProbePlan("P_batt_des", "P_batt", "battery", 10, 0.01, wait_s=0.3)
            await ProbeEnd(tx, WIRE, plan).run()
        finally:
            tx.close()

    with pytest.raises(NetcheckError, match="no answer from the battery end of P_batt_des"):
        run(alone())


def test_the_measuring_end_gives_up_on_a_sender_that_never_comes(run):
    async def alone():
        rx = UdpPlane(udp_ports())
        await rx.open(["P_batt_des"])
        try:
            await MeasureEnd(rx, WIRE, "P_batt", "vehicle", wait_s=0.2).run()
        finally:
            rx.close()

    with pytest.raises(NetcheckError, match=r"nothing from the vehicle end within 0\.2 s"):
        run(alone())


def test_with_system_clocks_the_offset_is_zero_within_the_bound_and_the_table_says_so(run):
    """One host, one clock: `--clock system` with a 1 ms bound measures the emulated delay
    with no offset taken off, and says the bound beside the mean only when it matters."""
    plan = ProbePlan("P_batt_des", "P_batt", "battery", STEPS, 0.01,
                     delay_ms=np.full(STEPS, 20.0), lost=np.zeros(STEPS, bool), wait_s=5.0,
                     pings=8, clock_bound_ns=1_000_000)
    probed, m = run(netcheck(plan, udp_ports()))
    s = m.summary()
    c = s["clock_offset"]
    assert c["clock"] == "system" and c["offset_ms"] == 0.0 and c["error_ms"] == 1.0
    assert probed.end.offset.system_bound_ns == 1_000_000  # it travelled in the end message
    # One clock, nothing taken off: no sample arrives before its emulated 20 ms (less the
    # emulated network's 1-ms release allowance); load only makes them later.
    assert s["delay_ms"]["min"] >= 20.0 - 1.0 - 0.05
    assert "may be off" not in table(s)  # 1 ms is within a tenth of 20 ms
    wide = replace(m, offset=replace(m.offset, system_bound_ns=5_000_000))
    mean_line = table(wide.summary()).splitlines()[1]
    assert mean_line.startswith("one-way delay  mean") and "may be off by up to +-5.00" in \
        mean_line
