"""Who may steer a rig (issue 24): one coordinator per campaign, own client ids, an e-stop
latch that lives on the broker and is cleared only by the press it answers, a private
broker that admits only the campaign's principals. Real mosquitto, real processes."""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import aiomqtt
import pytest

from idhil.runtime.broker import credentials
from idhil.runtime.broker.client import make_client
from idhil.runtime.broker.mosquitto import Broker, free_port
from idhil.runtime.config.access import BrokerAccess

pytestmark = pytest.mark.slow  # processes of their own

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]


async def retained(url: str, topic: str, access: BrokerAccess | None = None,
                   seconds: float = 0.5) -> dict[str, bytes]:
    """The retained messages under `topic` (topic -> payload)."""
    got: dict[str, bytes] = {}
    async with make_client(url, f"test-{time.time_ns()}", access) as c:
        await c.subscribe(topic, qos=1)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                async for m in c.messages:
                    got[m.topic.value] = bytes(m.payload)
    return got


def wait_for(check, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if check():
            return
        time.sleep(0.1)
    raise AssertionError("timed out")


def status_of(url: str, campaign: str, site: str) -> dict:
    got = asyncio.run(retained(url, f"idhil/{campaign}/status/{site}"))
    payload = got.get(f"idhil/{campaign}/status/{site}", b"")
    return json.loads(payload) if payload else {}


def coordinator(cfg: Path, url: str, out: Path) -> subprocess.Popen:
    return subprocess.Popen([*IDHIL, "campaign", str(cfg), "--realtime", "--broker", url,
                             "--auto", "--iterations", "0", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_second_coordinator_exits_naming_the_holder_and_the_lease_dies_with_it(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[campaign]\nname = "lease"\n[realtime]\nready_timeout_s = 60.0\n')
    with Broker() as broker:
        first = coordinator(cfg, broker.url, tmp_path / "a")
        try:
            # No site is up: the first waits for them, holding the campaign.
            wait_for(lambda: asyncio.run(retained(broker.url, "idhil/lease/lease")))
            claim = json.loads(asyncio.run(retained(broker.url, "idhil/lease/lease"))
                               ["idhil/lease/lease"])
            second = subprocess.run(
                [*IDHIL, "campaign", str(cfg), "--realtime", "--broker", broker.url, "--auto",
                 "--iterations", "0", "--out", str(tmp_path / "b")],
                capture_output=True, text=True, timeout=60)
            assert second.returncode == 2, second.stderr[-2000:]
            line = second.stderr.strip().splitlines()[-1]
            assert f"held by coordinator session {claim['session']}" in line, line
            assert first.poll() is None  # the holder was not disturbed
            log = (Path(broker._dir.name) / "mosquitto.log").read_text()
            assert "already connected" not in log  # no client id was taken from another
        finally:
            first.kill()  # dies without a word: its last will gives the campaign up
            first.communicate()
        wait_for(lambda: not asyncio.run(retained(broker.url, "idhil/lease/lease")), 10.0)


def press(url: str, campaign: str, principal: str, press_id: str) -> None:
    async def send() -> None:
        async with make_client(url, f"test-press-{time.time_ns()}") as c:
            await c.publish(f"idhil/{campaign}/estop/{principal}", json.dumps(
                {"by": "test", "reason": "latch", "t_ns": time.time_ns(), "id": press_id}),
                qos=1, retain=True)

    asyncio.run(send())


def test_a_site_that_starts_while_an_estop_is_latched_comes_up_latched(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[campaign]\nname = "latch"\n')
    with Broker() as broker:
        press(broker.url, "latch", "operator", "p-1")
        site = subprocess.Popen([*IDHIL, "run", str(cfg), "--site", "vehicle", "--broker",
                                 broker.url, "--out", str(tmp_path)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            wait_for(lambda: status_of(broker.url, "latch", "vehicle").get("state")
                     == "estopped", 60.0)
            # A clear for another press is refused and counted; the latch holds.
            asyncio.run(publish_anonymously(broker.url, "idhil/latch/clear",
                                            b'{"by": "x", "press": "p-2"}'))
            wait_for(lambda: status_of(broker.url, "latch", "vehicle").get("refused", {})
                     .get("press") == 1, 10.0)
            assert status_of(broker.url, "latch", "vehicle")["state"] == "estopped"
            done = subprocess.run([*IDHIL, "estop", "--broker", broker.url, "--campaign",
                                   "latch", "--clear"], capture_output=True, text=True,
                                  timeout=30)
            assert done.returncode == 0 and "p-1" in done.stderr, done.stderr
            wait_for(lambda: status_of(broker.url, "latch", "vehicle").get("state")
                     == "ready", 10.0)
            assert not asyncio.run(retained(broker.url, "idhil/latch/estop/+"))  # removed
        finally:
            site.terminate()
            site.communicate(timeout=30)


async def publish_anonymously(url: str, topic: str, payload: bytes,
                              access: BrokerAccess | None = None) -> None:
    async with make_client(url, f"outsider-{time.time_ns()}", access) as c:
        await c.publish(topic, payload, qos=1)


def test_the_private_broker_admits_only_the_campaigns_principals_and_only_they_clear(
        tmp_path):
    url_port = free_port()
    url = f"mqtt://127.0.0.1:{url_port}"
    creds = credentials.make(tmp_path / ".broker", "priv", url)
    engine = BrokerAccess(username="engine", password_file=str(creds.password_files["engine"]))
    battery = BrokerAccess(username="battery",
                           password_file=str(creds.password_files["battery"]))
    button = BrokerAccess(username="estop", password_file=str(creds.password_files["estop"]))
    with Broker(port=url_port, auth=creds):
        with pytest.raises(aiomqtt.MqttError):  # anonymous: not even connected
            asyncio.run(publish_anonymously(url, "idhil/priv/clear", b'{"by": "intruder"}'))

        async def scenario() -> list[tuple[str, bytes]]:
            async with make_client(url, "listener", battery) as c:
                await c.subscribe("idhil/priv/clear", qos=1)
                await c.subscribe("idhil/priv/data/P_batt_des", qos=1)
                await publish_anonymously(url, "idhil/priv/clear",
                                          b'{"by": "engine", "press": "p"}', engine)
                await publish_anonymously(url, "idhil/priv/data/P_batt_des", b"forged",
                                          engine)
                await publish_anonymously(url, "idhil/priv/clear",
                                          b'{"by": "button", "press": "p"}', button)
                got = []
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(1.0):
                        async for m in c.messages:
                            got.append((m.topic.value, bytes(m.payload)))
                return got

        # The engine site may neither clear nor write the vehicle's signal; the button clears.
        assert asyncio.run(scenario()) == [("idhil/priv/clear",
                                            b'{"by": "button", "press": "p"}')]
    # The e-stop's config that the private broker's campaign prints works as written.
    done = subprocess.run([*IDHIL, "estop", str(creds.folder / "estop.toml")],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "nothing listens" in done.stderr  # broker gone: said
