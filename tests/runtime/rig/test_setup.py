"""Readying a rig site's device for a run (runtime/rig/setup.py), against the stand-ins:
the device must be the one the config names, the site takes remote control and holds it,
and the device's watchdog is set and verified by reading it back."""

from __future__ import annotations

import asyncio
from dataclasses import replace

import pytest

from idhil.runtime.config import schema as config
from idhil.runtime.config.toml import ConfigError
from idhil.runtime.rig.setup import open_adapter
from idhil.sim.standins.dyno_device import DynoDeviceConfig
from idhil.sim.standins.serve import StandinOptions, start_standin

OPTS = StandinOptions(stream_delay_s=0.0, can_delay_s=0.0,
                      dyno=DynoDeviceConfig(start_time_s=0.05))


def rig_config(**sites: object) -> config.Config:
    cfg = config.default()
    eng = replace(cfg.sites.engine, **{k: v for k, v in sites.items() if "dyno" in k})
    bat = replace(cfg.sites.battery, **{k: v for k, v in sites.items() if "cycler" in k})
    return config.validate(replace(cfg, sites=config.SitesConfig(eng, bat)))


def test_the_battery_site_holds_the_cycler_with_its_watchdog_set(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], OPTS) as s:
            cfg = rig_config(cycler=s.address("stream"), cycler_watchdog_s=3.5)
            adapter = await open_adapter("battery", cfg, (3.3, 0.0))
            d = s.device
            assert d.remote and d.output_on and d.lock.owner is not None
            assert d.watchdog_on and d.watchdog_s == 3.5
            await adapter.close()
            assert not d.output_on and d.lock.owner is None

    run(main())


def test_the_engine_site_sets_the_ak_watchdog_and_starts_the_test_bed(run):
    async def main():
        listen = ["tcp://127.0.0.1:0", "can+socketcand://127.0.0.1:0"]
        async with await start_standin("dyno", listen, OPTS) as s:
            cfg = rig_config(dyno_ak=s.address("stream"), dyno_can=s.address("can"),
                             dyno_watchdog_s=1.5)
            adapter = await open_adapter("engine", cfg, (0.0, 0.0))
            assert s.device.remote and s.device.ak_watchdog_s == 1.5
            assert s.device.state.value == "SSTA" and s.device.lock.owner is not None
            await adapter.close()
            assert s.device.state.value == "STBY"

    run(main(), timeout=30)


def test_a_device_with_another_identity_is_not_readied_and_its_link_is_closed(run):
    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], OPTS) as s:
            cfg = rig_config(cycler=s.address("stream"), cycler_idn="Bitrode,FTV")
            with pytest.raises(ConfigError, match=r"sites\.battery\.cycler_idn: the cycler at "):
                await open_adapter("battery", cfg, (3.3, 0.0))
            d = s.device
            assert not d.remote and not d.output_on
            for _ in range(100):  # the stand-in sees the site's hang-up a moment later
                if not any(x.name.startswith("LAN") for x in d.sessions):
                    break
                await asyncio.sleep(0.01)
            assert not any(x.name.startswith("LAN") for x in d.sessions)

    run(main())


def test_an_estop_during_readying_stops_it_before_anything_is_switched_on(run):
    """The gate is asked right before each step that energizes: with an e-stop latched by
    then, the cycler's output is never switched on and the test bed never started."""
    from idhil.runtime.rig.setup import ReadyingStopped

    async def main():
        listen = ["tcp://127.0.0.1:0", "can+socketcand://127.0.0.1:0"]
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], OPTS) as c, \
                await start_standin("dyno", listen, OPTS) as d:
            cfg = rig_config(cycler=c.address("stream"), dyno_ak=d.address("stream"),
                             dyno_can=d.address("can"))
            asked: list[bool] = []

            def may_energize() -> bool:  # the e-stop latched during readying: no
                device = (c, d)[len(asked)].device  # the cycler's readying, then the dyno's
                asked.append(device.remote)
                return False

            with pytest.raises(ReadyingStopped, match="before switching the output on"):
                await open_adapter("battery", cfg, (3.3, 0.0), may_energize=may_energize)
            with pytest.raises(ReadyingStopped, match="before starting the test bed"):
                await open_adapter("engine", cfg, (0.0, 0.0), may_energize=may_energize)
            assert asked == [True, True]  # asked after taking remote, i.e. during readying
            assert not c.device.output_on
            assert 1.0 not in c.log.values("output")
            assert d.device.state.value == "STBY"

    run(main(), timeout=30)


def test_a_readied_cycler_is_held_at_rest_past_its_own_watchdog_until_the_start(run):
    """The readiness barrier may last longer than the cycler's watchdog: the adapter's hold
    feeds it (an exchange at rest every 0.1 s), so the output is still on and the readback
    fresh when the start comes."""

    async def main():
        async with await start_standin("cycler", ["tcp://127.0.0.1:0"], OPTS) as s:
            cfg = rig_config(cycler=s.address("stream"), cycler_watchdog_s=0.5)
            adapter = await open_adapter("battery", cfg, (3.3, 0.0))
            start = asyncio.Event()
            holding = asyncio.create_task(adapter.hold(start))
            await asyncio.sleep(1.2)  # more than twice the device's watchdog
            start.set()
            await holding
            on, error = s.device.output_on, adapter.error
            _, fresh = adapter.reading()
            await adapter.close()
            return on, error, fresh, adapter.pending

    on, error, fresh, pending = run(main(), timeout=30)
    assert on and not error and fresh
    assert pending is None or pending.done()  # the first step finds no exchange in flight
