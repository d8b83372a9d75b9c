"""Stand-ins as processes: where they listen is printed, every listener answers, SIGTERM
ends them cleanly, a bad URL is one clear line and exit status 2; the set point log."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from idhil.bridges.devices.ak_client import AkClient, AkLinkConfig
from idhil.bridges.transports.can import connect_can
from idhil.bridges.transports.stream import connect_stream
from idhil.sim.standins.serve import StandinOptions, serve, start_standin
from idhil.sim.standins.setpoint_log import SetpointLog

ROOT = Path(__file__).resolve().parents[3]


def spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "idhil.sim.standins", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def read_addresses(p: subprocess.Popen[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    assert p.stdout is not None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        if not line or line.startswith("ready"):
            break
        _, requested, address = line.split()
        out[requested] = address
    return out


@pytest.mark.slow  # processes of its own
def test_a_dyno_process_prints_its_addresses_answers_on_each_and_stops_on_sigterm(run, tmp_path):
    log = tmp_path / "dyno.jsonl"
    p = spawn("dyno", "--listen", "tcp://127.0.0.1:0", "--listen", "serial+pty://",
              "--listen", "can+socketcand://127.0.0.1:0", "--log", str(log))
    try:
        addr = read_addresses(p)
        assert addr["tcp://127.0.0.1:0"].startswith("tcp://127.0.0.1:")
        assert addr["serial+pty://"].startswith("/dev/pts/")
        assert addr["can+socketcand://127.0.0.1:0"].startswith("can://socketcand/127.0.0.1:")

        async def main():
            for url in (addr["tcp://127.0.0.1:0"], f"serial://{addr['serial+pty://']}"):
                ak = AkClient(AkLinkConfig(url, max_rate_hz=100.0))
                assert (await ak.request("ASTZ")).data[1] == "STBY"  # one device, two lines
                await ak.request("SREM")
                await ak.request("EDRZ", "900")
                await ak.close()
            ch = await connect_can(addr["can+socketcand://127.0.0.1:0"])
            await ch.close()

        run(main())
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=10) == 0
    finally:
        p.kill()
        p.communicate()  # reaps it and closes its pipes
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    assert [(e["name"], e["via"], e["accepted"]) for e in entries] == [
        ("speed_rad_s", "ak", True), ("speed_rad_s", "ak", True)]
    assert entries[0]["value"] == pytest.approx(900 * 3.141592653589793 / 30)


@pytest.mark.slow  # processes of its own
def test_a_bad_listen_url_exits_2_with_one_clear_line():
    p = spawn("cycler", "--listen", "ftp://nowhere")
    _, err = p.communicate(timeout=20)
    assert p.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "ftp://nowhere" in lines[0] and "Traceback" not in err


def test_serve_runs_until_cancelled_and_reports_when_ready(run):
    async def main():
        seen: list[str] = []
        task = asyncio.create_task(serve("cycler", ["tcp://127.0.0.1:0"],
                                         StandinOptions(stream_delay_s=0.0),
                                         ready=lambda s: seen.extend(s.addresses)))
        while not seen:
            await asyncio.sleep(0.01)
        st = await connect_stream(seen[0])
        await st.write(b"*IDN?\n")
        assert (await st.read_until(b"\n", 1.0)).startswith(b"idhil")
        await st.close()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    run(main())


def test_unknown_kinds_and_missing_listeners_are_refused(run):
    from idhil.bridges.errors import UrlError

    with pytest.raises(UrlError, match="unknown stand-in kind"):
        run(start_standin("oven", ["tcp://127.0.0.1:0"]))
    with pytest.raises(UrlError, match="at least one"):
        run(start_standin("dyno", []))


def test_the_set_point_log_lists_values_and_finds_outliers(tmp_path):
    path = tmp_path / "log.jsonl"
    log = SetpointLog(path)
    log.record("current_a", 10.0, True, "scpi")
    log.record("current_a", 250.0, False, "scpi")
    log.record("output", 1.0, True, "scpi")
    log.close()
    assert log.values("current_a") == [10.0, 250.0]
    assert [e.value for e in log.outside("current_a", -200, 200)] == [250.0]
    back = SetpointLog.read_jsonl(path)
    assert back == log.entries and back[0].t_s > 1e9
