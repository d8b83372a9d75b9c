"""The cycler driver against the cycler stand-in over real transports: a pseudo-terminal
and TCP (SCPI), socketcand (CAN). Remote-mode refusal, clamping, every fault ending in the
safe state, and a set point log with nothing outside the limits."""

from __future__ import annotations

import asyncio
import logging
import math
import time

import pytest

from idhil.bridges.codecs.scpi_errors import ScpiDeviceError
from idhil.bridges.devices.cycler import Cycler, CyclerConfig, CyclerLimits
from idhil.bridges.devices.scpi_client import ScpiClient
from idhil.bridges.errors import (
    DeviceRefused,
    DriverFaulted,
    FrameError,
    LimitError,
    LinkDown,
    LinkTimeout,
    ProtectionTrip,
)
from idhil.sim import battery_cell as bc
from idhil.sim.rig import IDEAL
from idhil.sim.standins.cycler_device import CyclerDeviceConfig
from idhil.sim.standins.serve import Standin, StandinOptions, start_standin

# The driver's tests read back at once what they set, exactly: the stand-in's ideal rig (its
# current loop, acquisition and sensor noise are tested in tests/sim/standins).
IDEAL_CYCLER = CyclerDeviceConfig(rig=IDEAL)
FAST = StandinOptions(stream_delay_s=0.0, can_delay_s=0.0, cycler=IDEAL_CYCLER)


def driver_url(standin: Standin, kind: str = "stream") -> str:
    addr = standin.address(kind)
    return addr if "://" in addr else f"serial://{addr}"


async def powered(cfg: CyclerConfig) -> Cycler:
    """A connected cycler in remote mode with its output on, as a run finds it."""
    cy = Cycler(cfg)
    await cy.connect()
    await cy.remote()
    await cy.output(True)
    return cy


def assert_log_within(standin: Standin, lim: CyclerLimits) -> None:
    log = standin.log
    assert log.entries, "the stand-in received set points"
    assert log.outside("current_a", lim.i_min, lim.i_max) == []
    assert log.outside("power_w", lim.p_min, lim.p_max) == []


@pytest.mark.parametrize("listen", ["serial+pty://", "tcp://127.0.0.1:0"])
def test_current_set_point_and_readback_over_scpi(run, listen):
    async def main():
        async with await start_standin("cycler", [listen], FAST) as s:
            cy = Cycler(CyclerConfig(driver_url(s), timeout_s=0.5))
            async with cy:
                assert (await cy.identify()).startswith("idhil,cycler stand-in")
                await cy.remote()
                r = await cy.output(True)
                assert r.output_on and r.current_a == 0.0
                r = await cy.set_current(20.0)
                cell = s.device.config.cell
                assert r.current_a == pytest.approx(20.0)
                assert r.voltage_v == pytest.approx(s.device.emf() - cell.r0_ohm * 20.0, abs=2e-3)
                r = await cy.set_power(30.0)
                assert r.power_w == pytest.approx(30.0, rel=1e-3)
                assert r.rtt_s < 0.5 and not r.clamps
            assert cy.last_safe is not None and cy.last_safe.ok  # closed through safe state
            assert not s.device.output_on and s.device.current_set_a == 0.0
            assert_log_within(s, cy.config.limits)

    run(main())


def test_current_set_point_and_readback_over_can_socketcand(run):
    async def main():
        async with await start_standin("cycler", ["can+socketcand://127.0.0.1:0"], FAST) as s:
            cy = Cycler(CyclerConfig(s.address("can"), timeout_s=0.5))
            async with cy:
                await cy.remote()
                await cy.output(True)
                r = await cy.set_current(-15.0)  # charging
                assert r.current_a == pytest.approx(-15.0, abs=0.01)
                assert r.voltage_v > s.device.emf()
                assert s.device.remote and s.device.output_on
            assert not s.device.output_on
            assert_log_within(s, cy.config.limits)

    run(main())


def test_without_remote_mode_the_cycler_refuses_and_the_driver_latches_a_fault(run, caplog):
    caplog.set_level(logging.WARNING, logger="idhil.bridges.devices.cycler")

    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            cy = Cycler(CyclerConfig(driver_url(s), timeout_s=0.5))
            await cy.connect()
            with pytest.raises(ScpiDeviceError, match=r"-221.*local mode") as e:
                await cy.set_current(5.0)
            assert driver_url(s) in str(e.value)
            assert cy.fault is e.value
            assert cy.last_safe is not None and not cy.last_safe.confirmed  # refused too
            with pytest.raises(DriverFaulted, match="latched"):
                await cy.set_current(5.0)
            assert s.device.current_set_a == 0.0 and not s.device.output_on
            await cy.close()

    run(main())
    latched = [r for r in caplog.records if r.name == "idhil.bridges.devices.cycler"]
    assert len(latched) == 1 and latched[0].levelno == logging.WARNING
    assert "fault latched" in latched[0].getMessage()


def test_can_without_remote_mode_is_refused_too(run):
    async def main():
        async with await start_standin("cycler", ["can+socketcand://127.0.0.1:0"], FAST) as s:
            cy = Cycler(CyclerConfig(s.address("can"), timeout_s=0.5))
            await cy.connect()
            with pytest.raises(DeviceRefused, match="not in remote"):
                await cy.set_current(5.0)
            assert not s.device.output_on
            await cy.close()

    run(main())


def test_set_points_beyond_the_limits_are_clamped_and_reported(run):
    lim = CyclerLimits(i_min=-30.0, i_max=50.0, p_min=-100.0, p_max=150.0)

    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            async with Cycler(CyclerConfig(driver_url(s), lim, timeout_s=0.5)) as cy:
                await cy.remote()
                await cy.output(True)
                r = await cy.set_current(80.0)
                assert r.setpoint == 50.0 and r.current_a == pytest.approx(50.0)
                assert [(c.name, c.requested, c.applied) for c in r.clamps] == [
                    ("current_a", 80.0, 50.0)]
                r = await cy.set_current(-1e6)
                assert r.setpoint == -30.0
                r = await cy.set_power(400.0)
                assert r.setpoint == 150.0
                assert cy.clamps.counts == {"current_a": 2, "power_w": 1}
                n = len(s.log.entries)
                with pytest.raises(LimitError, match="not sent"):
                    await cy.set_current(math.nan)
                assert len(s.log.entries) == n and cy.fault is None  # nothing went out
            assert_log_within(s, lim)
            assert max(s.log.values("current_a")) == 50.0

    run(main())


def test_the_device_own_range_check_is_reported_in_scpi_terms(run):
    """With driver limits wider than the device's (a misconfiguration), the device refuses
    with -222 and the driver goes safe."""

    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            wide = CyclerLimits(i_min=-500.0, i_max=500.0)
            cy = await powered(CyclerConfig(driver_url(s), wide, timeout_s=0.5))
            with pytest.raises(ScpiDeviceError, match="-222"):
                await cy.set_current(300.0)
            assert cy.last_safe is not None and cy.last_safe.ok
            assert s.device.current_set_a == 0.0 and not s.device.output_on
            await cy.close()

    run(main())


FAULTS = [
    ("garble_replies", FrameError, "control character|not ASCII|not a number"),
    ("truncate_replies", FrameError, "response field"),
    ("unterminated_replies", LinkTimeout, "no b'\\\\n'-terminated reply"),
]


@pytest.mark.parametrize(("fault", "error", "match"), FAULTS)
def test_a_bad_reply_is_a_clear_error_and_ends_in_the_safe_state(run, fault, error, match):
    async def main():
        async with await start_standin("cycler", ["serial+pty://"], FAST) as s:
            url = driver_url(s)
            cy = await powered(CyclerConfig(url, timeout_s=0.2, supervisory_timeout_s=0.3))
            await cy.set_current(10.0)
            setattr(s.faults, fault, 1)
            t0 = time.monotonic()
            with pytest.raises(error, match=match) as e:
                await cy.set_current(12.0)
            assert url in str(e.value)
            assert time.monotonic() - t0 < 2.0
            assert cy.last_safe is not None and cy.last_safe.ok, cy.last_safe
            assert (cy.command.setpoint, cy.command.output_on) == (0.0, False)
            assert not s.device.output_on and s.device.current_set_a == 0.0
            assert s.log.values("output")[-1] == 0.0
            cy.reset_fault()
            r = await cy.read()  # the line is clean again
            assert not r.output_on
            await cy.close()

    run(main())


def test_a_device_that_stops_answering_times_out_and_is_still_sent_to_safe(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            cy = await powered(CyclerConfig(driver_url(s), timeout_s=0.05,
                                            supervisory_timeout_s=0.1))
            await cy.set_current(10.0)
            s.faults.mute = True
            t0 = time.monotonic()
            with pytest.raises(LinkTimeout, match=r"within 50\.0 ms"):
                await cy.set_current(11.0)
            assert time.monotonic() - t0 < 1.5  # the step, then a bounded safe state
            assert cy.last_safe is not None and not cy.last_safe.confirmed
            assert not s.device.output_on  # the safe command reached the device anyway
            s.faults.mute = False
            cy.reset_fault()
            assert (await cy.read()).output_on is False
            await cy.close()

    run(main())


def test_a_dropped_link_is_reconnected_for_the_safe_state(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            cy = await powered(CyclerConfig(driver_url(s), timeout_s=0.5))
            s.faults.hang_up = 1
            with pytest.raises(LinkDown):
                await cy.set_current(10.0)
            assert cy.last_safe is not None and cy.last_safe.ok
            assert not s.device.output_on
            await cy.close()

    run(main())


def test_a_readback_voltage_outside_the_protection_window_trips(run):
    async def main():
        opts = StandinOptions(stream_delay_s=0.0, cycler=IDEAL_CYCLER)
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], opts) as s:
            lim = CyclerLimits(v_min=2.0, v_max=3.4)
            cy = await powered(CyclerConfig(driver_url(s), lim, timeout_s=0.5))
            with pytest.raises(ProtectionTrip, match=r"outside \[2, 3.4\] V"):
                await cy.set_current(-30.0)  # charging lifts the voltage above 3.4 V
            assert not s.device.output_on
            await cy.close()

    run(main())


def test_limits_must_contain_zero():
    with pytest.raises(LimitError, match="excludes zero"):
        CyclerLimits(i_min=1.0)
    assert bc.CellParams().v_max < CyclerLimits().v_max


def test_a_late_reply_is_never_taken_for_the_answer_to_a_later_line(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            cy = await powered(CyclerConfig(driver_url(s), timeout_s=0.05))
            s.faults.late_replies, s.faults.late_s = 1, 0.12
            with pytest.raises(LinkTimeout):
                await cy.set_current(10.0)
            rep = cy.last_safe
            assert rep is not None and rep.ok, rep  # the late 10 A readback was flushed
            cy.reset_fault()
            r = await cy.remote()  # a one-field reply: not confused with the stale four
            assert not r.output_on and r.current_a == 0.0
            await cy.close()

    run(main())


def test_local_goes_safe_then_hands_control_back(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            cy = await powered(CyclerConfig(driver_url(s), timeout_s=0.5))
            await cy.set_current(5.0)
            rep = await cy.local()
            assert rep.ok and rep.steps[-1] == "local mode", rep
            assert not s.device.remote and not s.device.output_on
            await cy.close(safe=False)

    run(main())


def test_a_refused_supervisory_query_is_explained_by_the_instruments_own_error(run):
    """An instrument answers nothing to a line it refuses; a supervisory query then asks
    SYST:ERR? why, instead of reporting a bare timeout."""

    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            client = ScpiClient(driver_url(s))
            with pytest.raises(LinkTimeout):
                await client.query(":SYST:BOGUS?", 1, 0.1)
            with pytest.raises(ScpiDeviceError, match=r"-113,'Undefined header;:OUTP:PROT:X"):
                await client.query(":OUTP:PROT:X 2;:SYST:ERR?", 1, 0.1, explain=True)
            assert await client.query("*OPC?", 1, 0.5) == ["1"]  # and the line is clean
            await client.close()

    run(main())


@pytest.mark.parametrize(("noise_a", "confirmed"), [(0.05, True), (0.6, False)])
def test_the_safe_state_is_confirmed_within_the_current_readings_accuracy(run, noise_a,
                                                                          confirmed):
    """Output off reads 0 A with the sensor's noise on it: within +-0.1 % of full scale
    (0.2 A at 200 A) it is confirmed, every time; a reading beyond that band is a genuine
    'NOT confirmed' and the report says what it read against which band."""
    from dataclasses import replace

    from idhil.sim.rig import RigParams

    rig = RigParams(cell_current_noise_a=noise_a)
    opts = replace(FAST, cycler=CyclerDeviceConfig(rig=rig, seed=3))

    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], opts) as s:
            cy = await powered(CyclerConfig(driver_url(s), timeout_s=0.5))
            reports = []
            for _ in range(12):
                await cy.set_current(5.0)
                await asyncio.sleep(0.011)  # a new acquisition each time
                reports.append(await cy.safe_state())
                await cy.output(True)
            await cy.close()
            return reports

    reports = run(main())
    assert CyclerConfig("tcp://x:1").zero_band_a == pytest.approx(0.2)
    if confirmed:
        assert all(r.confirmed and r.ok for r in reports), [str(r) for r in reports]
    else:
        bad = [r for r in reports if not r.confirmed]
        assert bad and all("within +-0.2 A" in e for r in bad for e in r.errors)


def test_the_error_queue_is_drained_in_one_round_trip_with_syst_err_all(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            client = ScpiClient(driver_url(s))
            await client.send(":SYST:BOGUS 1")
            await client.send(":SOUR:CURR 5")  # not in remote mode: a settings conflict
            entries = await client.errors(0.5)
            assert [e.code for e in entries] == [-113, -221]
            assert client.has_error_all is True
            assert await client.errors(0.5) == []  # emptied
            await client.close()

    run(main())


async def _old_instrument(reader, writer) -> None:
    """An instrument from before SYST:ERR:ALL?: it answers SYST:ERR? only, and queues -113
    (answering nothing) for any other query, as IEEE 488.2 has it."""
    queue = [(-222, "Data out of range")]
    while line := await reader.readline():
        header = line.decode().strip().upper()
        if header in (":SYST:ERR?", "SYST:ERR?"):
            code, text = queue.pop(0) if queue else (0, "No error")
            writer.write(f'{code},"{text}"\n'.encode())
            await writer.drain()
        else:
            queue.append((-113, "Undefined header"))


def test_an_instrument_without_syst_err_all_is_drained_one_entry_at_a_time(run):
    import asyncio

    async def main():
        server = await asyncio.start_server(_old_instrument, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        async with server:
            client = ScpiClient(f"tcp://127.0.0.1:{port}")
            # its own -222 comes back; the -113 our SYST:ERR:ALL? caused is left out
            assert [e.code for e in await client.errors(0.2)] == [-222]
            assert client.has_error_all is False
            assert await client.errors(0.2) == []  # SYST:ERR? from now on, no timeout
            await client.close()

    run(main())
