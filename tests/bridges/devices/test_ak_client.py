"""The AK client against the dyno stand-in over real TCP: at most 10 Hz, bounded replies,
refusals as errors, stale and garbled replies handled, reconnect after a drop."""

from __future__ import annotations

import time

import pytest

from idhil.bridges.backoff import Backoff
from idhil.bridges.codecs.ak_codes import AkCodes
from idhil.bridges.codecs.ak_telegram import AkReply, AkStatus
from idhil.bridges.devices.ak_client import AkClient, AkLinkConfig, AkRefused, number
from idhil.bridges.errors import BridgeConfigError, FrameError, LinkDown, LinkTimeout
from idhil.sim.standins.dyno_device import DynoDeviceConfig
from idhil.sim.standins.serve import StandinOptions, start_standin

OPTS = StandinOptions(stream_delay_s=0.0, dyno=DynoDeviceConfig(start_time_s=0.3))


def test_requests_are_spaced_to_at_most_ten_per_second(run):
    async def main():
        async with await start_standin("dyno", ["tcp://127.0.0.1:0"], OPTS) as s:
            ak = AkClient(AkLinkConfig(s.address("stream")))
            t0 = time.monotonic()
            for _ in range(4):
                r = await ak.request("ASTZ")
            assert time.monotonic() - t0 >= 0.3  # 4 telegrams, 3 intervals of 100 ms
            assert r.data == ("SMAN", "STBY") and ak.stats.replies == 4
            await ak.close()

    run(main())


def test_refusals_and_unknown_codes_raise_with_their_meaning(run):
    async def main():
        async with await start_standin("dyno", ["tcp://127.0.0.1:0"], OPTS) as s:
            url = s.address("stream")
            ak = AkClient(AkLinkConfig(url, max_rate_hz=100.0))
            with pytest.raises(AkRefused, match="offline") as e:
                await ak.request("STBY")
            assert e.value.status is AkStatus.OFFLINE and url in str(e.value)
            with pytest.raises(AkRefused, match=r"unknown function code \(\?\?\?\?\)"):
                await ak.request("XQZW")
            await ak.request("SREM")
            with pytest.raises(AkRefused, match="data error"):
                await ak.request("EDRZ", "99999")
            with pytest.raises(AkRefused, match="syntax"):
                await ak.request("EDRZ", "fast")
            ch1 = AkClient(AkLinkConfig(url, channel=1, max_rate_hz=100.0))
            with pytest.raises(AkRefused, match="not available"):
                await ch1.request("ASTZ")
            await ak.close()
            await ch1.close()

    run(main())


def test_busy_is_retried_until_the_device_is_free(run):
    async def main():
        async with await start_standin("dyno", ["tcp://127.0.0.1:0"], OPTS) as s:
            ak = AkClient(AkLinkConfig(s.address("stream"), max_rate_hz=50.0))
            await ak.request("SREM")
            await ak.request("SSTA")  # busy for 0.3 s
            t0 = time.monotonic()
            await ak.request("SSTP")
            assert ak.stats.busy_retries >= 5 and time.monotonic() - t0 >= 0.2
            assert s.device.state.value == "SPAU"
            await ak.close()

    run(main())


def test_error_status_digit_is_tracked(run):
    async def main():
        async with await start_standin("dyno", ["tcp://127.0.0.1:0"], OPTS) as s:
            ak = AkClient(AkLinkConfig(s.address("stream"), max_rate_hz=100.0))
            s.device.add_error(201)
            r = await ak.request("ASTF")
            assert (r.error_status, r.data) == (1, ("1", "201"))
            assert ak.error_status == 1 and ak.stats.status_changes == 1
            await ak.close()

    run(main())


def test_a_silent_device_times_out_and_a_late_partial_reply_is_flushed(run):
    async def main():
        async with await start_standin("dyno", ["tcp://127.0.0.1:0"], OPTS) as s:
            url = s.address("stream")
            ak = AkClient(AkLinkConfig(url, max_rate_hz=100.0, timeout_s=0.05))
            s.faults.unterminated_replies = 1
            t0 = time.monotonic()
            with pytest.raises(LinkTimeout, match=f"{url}: no reply to ASTZ within 50 ms"):
                await ak.request("ASTZ")
            assert time.monotonic() - t0 < 1.0  # 50 ms, with room for a loaded machine
            r = await ak.request("AVER")  # not confused by the half telegram
            assert r.data == (s.device.config.version,)
            s.faults.garble_replies = 1
            with pytest.raises(FrameError, match="control character"):
                await ak.request("ASTZ")
            assert (await ak.request("ASTZ")).data[0] == "SMAN"
            assert ak.stats.timeouts == 1 and ak.stats.bad_frames == 1
            await ak.close()

    run(main())


def test_the_link_is_reopened_after_the_device_hangs_up(run):
    async def main():
        async with await start_standin("dyno", ["tcp://127.0.0.1:0"], OPTS) as s:
            ak = AkClient(AkLinkConfig(s.address("stream"), max_rate_hz=100.0,
                                       backoff=Backoff(0.01, 2.0, 0.1, 3)))
            await ak.request("ASTZ")
            s.faults.hang_up = 1
            with pytest.raises(LinkDown):
                await ak.request("ASTZ")
            assert (await ak.request("ASTZ")).data[1] == "STBY"
            assert ak.opens == 2
            await ak.close()

    run(main())


def test_number_reads_a_data_word_or_says_what_is_wrong():
    assert number("dev", AkReply("ADRZ", 0, ("1500.0",))) == 1500.0
    for data in ((), ("x",), ("nan",)):
        with pytest.raises(FrameError, match="ADRZ"):
            number("dev", AkReply("ADRZ", 0, data))


def test_device_specific_codes_come_from_config_and_are_checked():
    codes = AkCodes(torque_demand="EALP")
    assert codes.name_of("EALP") == "torque_demand" and codes.name_of("EDRM") is None
    with pytest.raises(BridgeConfigError, match="group"):
        AkCodes(start="XSTA")
    with pytest.raises(BridgeConfigError, match="read"):
        AkCodes(read_speed="EDRX")
    with pytest.raises(BridgeConfigError, match="both"):
        AkCodes(stop="STBY")
    with pytest.raises(BridgeConfigError, match="4 letters"):
        AkCodes(start="SST")
