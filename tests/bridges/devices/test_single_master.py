"""Single master and watchdogs, row by row, with the drivers against the stand-ins over
real TCP and socketcand: a rig site holds its device's remote control exclusively (a
second controller is refused with the protocol's own error and cannot switch the device to
local), the drivers set the devices' watchdogs when they take control and verify them by
reading back, and a device's watchdog counts only its controller's traffic.

Every row ends on the same question: is the device where its controller, or its own
watchdog, put it, whatever the other client did?"""

from __future__ import annotations

import asyncio

import pytest

from idhil.bridges.codecs.scpi_errors import ScpiDeviceError
from idhil.bridges.devices.ak_client import AkClient, AkLinkConfig, AkRefused
from idhil.bridges.devices.cycler import Cycler, CyclerConfig
from idhil.bridges.devices.dyno import RPM, Dyno, DynoConfig
from idhil.bridges.devices.scpi_client import ScpiClient
from idhil.bridges.errors import DeviceRefused, DriverFaulted
from idhil.sim.rig import IDEAL
from idhil.sim.standins.cycler_device import CyclerDeviceConfig
from idhil.sim.standins.dyno_device import ERR_AK_WATCHDOG, DynoDeviceConfig, DynoState
from idhil.sim.standins.serve import Standin, StandinOptions, start_standin

# Set points read back exactly at once: the stand-ins' ideal rigs (their physics are tested
# in tests/sim/standins); what is tested here is who controls them.
FAST = StandinOptions(stream_delay_s=0.0, can_delay_s=0.0,
                      dyno=DynoDeviceConfig(start_time_s=0.05, rig=IDEAL),
                      cycler=CyclerDeviceConfig(rig=IDEAL))
DYNO = ["tcp://127.0.0.1:0", "can+socketcand://127.0.0.1:0"]


async def powered(url: str, **kw: object) -> Cycler:
    cy = Cycler(CyclerConfig(url, timeout_s=0.5, **kw))  # type: ignore[arg-type]
    await cy.connect()
    await cy.remote()
    await cy.output(True)
    await cy.set_current(10.0)
    return cy


def test_a_second_cycler_client_is_refused_and_cannot_switch_it_to_local(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            url = s.address("stream")
            site = await powered(url)
            other = Cycler(CyclerConfig(url, timeout_s=0.5))
            await other.connect()
            with pytest.raises(ScpiDeviceError, match=r"-203.*locked by another I/O session"):
                await other.remote()
            with pytest.raises(DriverFaulted):
                await other.set_current(0.0)
            other.reset_fault()
            report = await other.local()  # its safe state and its SYST:LOC, both refused
            assert not report.confirmed and any("-203" in e for e in report.errors)
            assert s.device.remote and s.device.output_on  # the site's run goes on
            r = await site.set_current(12.0)
            assert r.output_on and r.current_a == pytest.approx(12.0)
            await other.close(safe=False)
            await site.close()
            assert not s.device.output_on and site.last_safe is not None and site.last_safe.ok

    run(main())


def test_the_cycler_driver_sets_the_watchdog_and_reads_it_back(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            cy = await powered(s.address("stream"), watchdog_s=0.75)
            assert cy.watchdog_s == 0.75
            assert s.device.watchdog_on and s.device.watchdog_s == 0.75
            await cy.close()
        can_listen = ["can+socketcand://127.0.0.1:0"]
        async with await start_standin("cycler", can_listen, FAST) as s:
            cy = await powered(s.address("can"), watchdog_s=0.75)
            assert cy.watchdog_s is None  # cycler.dbc has no watchdog command
            await cy.close()

    run(main())


def test_a_watching_client_does_not_keep_the_cycler_on_when_its_controller_falls_silent(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], FAST) as s:
            url = s.address("stream")
            site = await powered(url, watchdog_s=0.2)
            watcher = ScpiClient(url)
            for _ in range(40):  # 0.4 s: the site silent, the watcher polling at 100 Hz
                await watcher.query("MEAS:VOLT?;MEAS:CURR?", 2, 0.5)
                await asyncio.sleep(0.01)
            assert not s.device.output_on  # the watchdog cut it all the same
            with pytest.raises(ScpiDeviceError, match="301"):
                await site.set_current(10.0)
            assert site.last_safe is not None and site.last_safe.ok
            await watcher.close()
            await site.close()

    run(main())


def test_a_second_ak_host_is_refused_and_cannot_switch_the_test_bed_to_manual(run):
    async def main():
        async with await start_standin("dyno", DYNO, FAST) as s:
            cfg = DynoConfig(s.address("stream"), s.address("can"), ak_max_rate_hz=50.0)
            site = Dyno(cfg)
            await site.connect()
            await site.remote()
            await site.start()
            other = AkClient(AkLinkConfig(cfg.ak_url, max_rate_hz=50.0))
            for code in ("SMAN", "STBY", "SREM"):
                with pytest.raises(AkRefused, match="offline") as e:
                    await other.request(code)
                assert e.value.code == code
            assert (await other.request("ASTZ")).data == ("SREM", "SSTA")  # it may read
            r = await site.step(800 * RPM, 50.0)
            assert r.state == "Run" and r.remote
            await other.close()
            await site.close()

    run(main())


def test_the_dyno_driver_sets_the_ak_watchdog_and_keeps_the_channel_alive(run):
    async def main():
        async with await start_standin("dyno", DYNO, FAST) as s:
            d = Dyno(DynoConfig(s.address("stream"), s.address("can"), ak_max_rate_hz=50.0,
                                ak_watchdog_s=0.2))
            await d.connect()
            await d.remote()
            assert d.watchdog_s == 0.2 and s.device.ak_watchdog_s == 0.2
            await d.start()
            for _ in range(50):  # 0.5 s over CAN alone: the keep-alive holds the watchdog off
                r = await d.step(800 * RPM, 50.0)
                await asyncio.sleep(0.01)
            assert r.state == "Run" and d.keepalives >= 3
            assert ERR_AK_WATCHDOG not in s.device.errors
            s.device.remote = False  # the operator takes the test bed at its panel
            with pytest.raises(DeviceRefused, match=r"left remote mode|manual"):
                for _ in range(100):
                    await d.step(800 * RPM, 50.0)
                    await asyncio.sleep(0.01)
            assert d.fault is not None
            await d.close(safe=False)

    run(main())


def ak_link(s: Standin) -> AkLinkConfig:
    return AkLinkConfig(s.address("stream"), max_rate_hz=100.0)


def test_the_ak_watchdog_puts_a_test_bed_driven_over_ak_alone_in_standby(run):
    """A host that drives the set points over AK and then falls silent; another host keeps
    polling the state. Without the watchdog the test bed would run on at the last set
    point."""

    async def main():
        async with await start_standin("dyno", DYNO, FAST) as s:
            host = AkClient(ak_link(s))
            watcher = AkClient(ak_link(s))
            for code, *data in (("SREM",), ("EWDG", "0.15"), ("SSTA",)):
                await host.request(code, *data)
            await asyncio.sleep(0.06)  # through the start's busy phase
            await host.request("EDRZ", "1200")
            assert (await host.request("AWDG")).data == ("0.15",)
            for _ in range(30):  # 0.3 s: the host silent, the watcher polling
                await watcher.request("ASTZ")
                await asyncio.sleep(0.01)
            assert s.device.state is DynoState.STANDBY
            st = await watcher.request("ASTZ")
            assert st.data == ("SREM", "STBY") and st.error_status > 0
            assert str(ERR_AK_WATCHDOG) in (await watcher.request("ASTF")).data
            await host.close()
            await watcher.close()

    run(main())


@pytest.mark.parametrize("first", ["serial+pty://", "can+socketcand://127.0.0.1:0"])
def test_a_cycler_driver_that_closes_gives_control_back_to_the_next_client(run, first):
    """A serial line and a CAN bus never hang up: the driver's close goes local (SYST:LOC,
    RemoteRequest 0), so a client on TCP then takes remote instead of getting -203."""
    async def main():
        async with await start_standin("cycler", [first, "tcp://127.0.0.1:0"], FAST) as s:
            first_addr, tcp = s.addresses
            cy = await powered(first_addr if "://" in first_addr else f"serial://{first_addr}")
            assert cy.holds_remote and s.device.lock.owner is not None
            await cy.close()
            assert not cy.holds_remote and s.device.lock.owner is None
            assert not s.device.remote and not s.device.output_on
            assert cy.last_safe is not None and cy.last_safe.ok, cy.last_safe
            assert cy.last_safe.steps[-1] == "local mode"
            nxt = await powered(tcp)
            assert s.device.remote and s.device.output_on
            await nxt.close()

    run(main())


def test_a_cycler_driver_that_never_took_control_sends_nothing_on_close(run):
    async def main():
        async with await start_standin("cycler", ["serial+pty://"], FAST) as s:
            url = f"serial://{s.address('stream')}"
            site = await powered(url)
            other = Cycler(CyclerConfig(url, timeout_s=0.5))
            await other.connect()
            assert await other.identify()
            await other.close(safe=False)
            assert s.device.remote and s.device.output_on  # the site still controls it
            assert (await site.set_current(5.0)).current_a == pytest.approx(5.0)
            await site.close()

    run(main())


def test_a_dyno_driver_that_closes_hands_the_test_bed_back_to_manual(run):
    async def main():
        async with await start_standin("dyno", DYNO, FAST) as s:
            d = Dyno(DynoConfig(s.address("stream"), s.address("can")))
            await d.connect()
            await d.remote()
            await d.start()
            await d.step(900 * RPM, 10.0)
            await d.close()
            assert not d.holds_remote and not s.device.remote and s.device.lock.owner is None
            assert d.last_safe is not None and d.last_safe.ok, d.last_safe

    run(main())
