"""Real time across sites: three site processes, the coordinator and a real mosquitto.

Tolerance between recorded and emulated one-way delays: a sample spends the emulated delay
plus the transport's share, the sender's timer granularity and the receiver's busy loop, a
few milliseconds at most on a loaded two-core machine: quantiles within 6 ms.

Tolerance between real-time and lockstep records of the same scenario and seed: the
emulated delays are the same draws, but in real time a sample also spends the transport's
fraction of a millisecond on the way and the clock's lateness, so a sample whose delay lies
within about a millisecond of a step boundary can be held one step later than in lockstep.
Stated bound: the receiver ages agree at >= 80 % of steps on the Internet link; the battery
power's median absolute difference is below 10 % of the network's own effect on it (its RMS
deviation from the zero-delay reference), and the battery energy over the window differs by
less than 10 % of the network's effect on that energy (the integral of the absolute deviation
from the reference). No RMS bound: a sample held one step later can move the instant the PMS
switches the engine on (a 17 kW step in demand) by a step or two, and the few dozen steps
around that instant then dominate an RMS (0.55 of the effect in one CI run whose median was
0.002 and whose energies agreed to 0.07 %). This machine's host also pauses it now and then
(stalls of 50-150 ms were seen in all processes at once), which bursts everything in flight.
"""

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import tomllib
from importlib.metadata import version
from pathlib import Path

import aiomqtt
import numpy as np
import pytest
from asammdf import MDF
from mcap.reader import make_reader

from idhil.runtime.broker.mosquitto import Broker, free_port
from idhil.runtime.campaign.export import export_campaign
from idhil.runtime.config import schema as config
from idhil.runtime.realtime.site_launcher import SiteLauncher
from idhil.runtime.records.mcap import read_messages, summarize
from idhil.runtime.records.run_record import load_npz, read_archive
from idhil.runtime.records.verdict import outcome
from tests.runtime.realtime.agreement import agreement
from tests.runtime.records.foxglove_client import FoxgloveClient
from tests.runtime.records.schema_check import invalid_messages

pytestmark = pytest.mark.slow  # real-time campaigns: site processes on the wall clock

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]
WINDOW = (0.0, 12.0)
STEPS = 1200


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("rt")
    # E over the Internet link's signal (the paper's metric): on the wall clock the LAN
    # signals' errors in a 12-s window are dominated by the instant the PMS switches the
    # engine on (a 17 kW step in its demand), which real-time jitter shifts by a step from run
    # to run; lockstep campaigns (deterministic) show the full metric converging. No
    # predictor: with the vehicle's forecast, run 0 of these 12 s is already within 10-20 % of
    # what learning reaches (lockstep: E/E0 0.83, 0.97), so the learning loop is shown on the
    # delay's own error; the forecast's real-time path is run by the UDP test and the faults.
    cfg = out / "rt.toml"
    cfg.write_text('[ilc]\nsignals = ["P_batt_des"]\npredictor = "none"\n')
    proc = subprocess.run(
        [*IDHIL, "campaign", str(cfg), "--realtime", "--window", "0:12", "--iterations", "2",
         "--auto", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    return Path(result["out"]), result


def test_three_sites_and_the_coordinator_learn_in_real_time(local_campaign):
    _, result = local_campaign
    its = result["iterations"]
    assert len(its) == 3 and not any(i["aborted"] for i in its)
    assert its[2]["E_ratio"] < 0.8 * its[0]["E_ratio"]
    # It ran on the wall clock: never faster than real time; the 1.5 s start margin and the
    # record exchange of each run make it slower, more so on a loaded machine.
    assert 0.4 < result["realtime_factor"] < 1.02


def test_every_site_mcap_has_every_step(local_campaign):
    root, _ = local_campaign
    for m in range(3):
        for site in ("vehicle", "engine", "battery"):
            ks = [msg["k"] for _, _, msg in read_messages(
                root / f"iter-{m:03d}" / f"{site}.mcap", {f"/{site}/signals"})]
            assert ks == list(range(STEPS)), (m, site)


def test_every_message_of_every_site_mcap_is_valid_against_its_channels_schema(local_campaign):
    root, _ = local_campaign
    for m in range(3):
        for site in ("vehicle", "engine", "battery"):
            path = root / f"iter-{m:03d}" / f"{site}.mcap"
            assert list(invalid_messages(path)) == [], path
            clock = [msg for _, _, msg in read_messages(path, {f"/{site}/clock"})]
            assert [c["k"] for c in clock] == list(range(STEPS))  # lateness at every step
            assert all(c["lateness_us"] >= 0 for c in clock)
            (stats,) = (msg for _, _, msg in read_messages(path, {f"/{site}/clock/stats"}))
            assert stats["steps"] == STEPS and stats["p99_us"] >= stats["p50_us"]


def test_every_site_mcap_ends_with_the_verdict_and_carries_the_config_and_version(
        local_campaign):
    root, _ = local_campaign
    # Whatever the coordinator decided (a loaded machine may abort a run), each file says it:
    # every file whose site sent its record (it had closed the file); a site that vanished
    # mid-run keeps its file as it left it.
    reason = json.loads((root / "iter-002" / "summary.json").read_text())["reason"]
    came = json.loads((root / "iter-002" / "realtime.json").read_text())["sites"]
    assert came, "no site's record came"
    for site in ("vehicle", "engine", "battery"):
        with (root / "iter-002" / f"{site}.mcap").open("rb") as f:
            reader = make_reader(f)
            messages = list(reader.iter_messages(log_time_order=False))
            meta = {md.name: md.metadata for md in reader.iter_metadata()}
            (config,) = (a for a in reader.iter_attachments() if a.name == "campaign.toml")
        assert meta["idhil"]["idhil_version"] == version("idhil")
        assert config.media_type == "application/toml"
        assert tomllib.loads(config.data.decode())["campaign"]["name"] == "case-study"
        if site not in came:
            assert "idhil.verdict" not in meta
            continue
        schema, channel, last = messages[-1]
        log = json.loads(last.data)
        assert channel.topic == f"/{site}/events" and schema.name == "foxglove.Log"
        assert log["kind"] == outcome(reason) and reason in log["message"]
        assert meta["idhil.verdict"]["learned_from"] == str(not reason).lower()
        assert ("run 2 learned from" in log["message"]) == (not reason)


def test_a_realtime_run_records_its_time_base_and_units_and_exports_to_mdf4(local_campaign,
                                                                           tmp_path):
    root, _ = local_campaign
    archive = read_archive(root / "iter-001" / "coupling.npz")
    np.testing.assert_allclose(archive.t, np.arange(STEPS) * 0.01, atol=1e-9)
    assert archive.units["I_cell"].unit == "A" and archive.units["P_batt/delay_ms"].unit == "ms"
    (path,) = export_campaign(root, "mdf", tmp_path, iteration=1)
    summary = json.loads((root / "iter-001" / "summary.json").read_text())
    armed = int(summarize(root / "iter-001" / "battery.mcap")["metadata"]["idhil"]["start_at_ns"])
    # The site records step 0's instant on its own clock (the coordinator's start instant
    # plus the site's estimated offset, realtime.site_process); on one host that is well
    # under a millisecond.
    assert abs(summary["start_ns"] - armed) < 1_000_000
    assert summary["start_clock"].startswith("real-time start")
    with MDF(path) as mdf:
        soc = mdf.get("battery.SOC", ignore_invalidation_bits=True)
        assert soc.unit == "-"
        np.testing.assert_array_equal(soc.samples, archive.sites["battery"].signal("SOC"))
        # The header's start is the instant the coordinator armed step 0 for (to the us).
        assert abs(mdf.header.start_time.timestamp() * 1e9 - summary["start_ns"]) < 1e3
        assert "real-time start" in mdf.header.description
    with (root / "iter-001" / "battery.mcap").open("rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    signals = json.loads(next(s.data for s in schemas if s.name == "idhil.SiteSignals"))
    assert signals["properties"]["values"]["properties"]["I_cell"]["description"].endswith("[A]")


def test_recorded_one_way_delays_match_the_emulated_ones(local_campaign):
    root, _ = local_campaign
    coupling, _ = load_npz(root / "iter-000" / "coupling.npz")
    emulated = coupling["P_batt_des"]["delay_ms"]
    lost = coupling["P_batt_des"]["lost"].astype(bool)
    seen = {msg["seq"]: msg["delay_ms"] for _, _, msg in read_messages(
        root / "iter-000" / "battery.mcap", {"/battery/link/P_batt_des/samples"})}
    seq = np.array(sorted(seen))
    measured = np.array([seen[s] for s in seq])
    extra = measured - emulated[seq]
    assert seq.size >= 0.95 * (STEPS - lost.sum())
    # On top of the emulated delay: the transport, the sender's timer granularity (asyncio
    # timers wake on whole milliseconds) and the receiver's event loop being busy stepping.
    assert abs(np.median(extra)) < 5.0
    assert abs(measured.mean() - emulated[~lost].mean()) < 5.0
    # The tail is this machine's: its host pauses it for 50-150 ms now and then, and every
    # sample in flight meanwhile arrives that much later.
    assert np.percentile(np.abs(extra), 95) < 60.0
    quantiles = (10, 25, 50, 75, 90)
    assert np.allclose(np.percentile(measured, quantiles),
                       np.percentile(emulated[~lost], quantiles), atol=6.0)


def test_realtime_and_lockstep_records_agree_within_the_stated_tolerance(local_campaign):
    root, _ = local_campaign
    got = agreement(root)
    assert got.within_bounds(), got.as_dict()


def test_report_shows_the_realtime_statistics(local_campaign):
    root, _ = local_campaign
    html = (root / "report.html").read_text()
    assert "Real-time statistics" in html and "clock_offsets" in html


def wait_for(pred, timeout: float, what: str) -> None:
    end = time.time() + timeout
    while time.time() < end:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_site_that_dies_aborts_the_run_everywhere_and_the_campaign_continues(tmp_path):
    cfg_text = config.dumps(config.with_overrides(config.default(), window=(0.0, 6.0)))
    cfg_text = cfg_text.replace('name = "case-study"', 'name = "rt-death"')
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(cfg_text)
    with Broker() as broker, SiteLauncher(cfg_file, broker.url, tmp_path) as sites:
        coord = subprocess.Popen(
            [*IDHIL, "campaign", str(cfg_file), "--realtime", "--broker", broker.url, "--auto",
             "--iterations", "2", "--out", str(tmp_path), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        state = tmp_path / "rt-death" / "state.json"
        mcap = tmp_path / "rt-death" / "iter-001" / "engine.mcap"
        wait_for(lambda: state.exists() and json.loads(state.read_text())["next_iteration"] >= 1
                 and mcap.exists() and mcap.stat().st_size > 20_000, 120, "run 1 under way")
        os.kill(sites.procs["engine"].pid, signal.SIGKILL)
        sites.procs["engine"].wait()
        time.sleep(2.0)
        sites.start("engine")  # the site comes back
        out, err = coord.communicate(timeout=180)
    assert coord.returncode == 0, err[-3000:]
    its = json.loads(out)["iterations"]
    assert [i["aborted"] for i in its] == [False, True, False]
    assert "engine" in its[1]["reason"] and "vanished" in its[1]["reason"]
    root = tmp_path / "rt-death"
    with np.load(root / "iter-001" / "feedforward.npz") as a, \
            np.load(root / "iter-002" / "feedforward.npz") as b:
        for key in a.files:
            assert np.array_equal(a[key], b[key]), key
    for site in ("vehicle", "battery"):  # the others stopped too, and said why
        events = [msg for _, _, msg in read_messages(root / "iter-001" / f"{site}.mcap",
                                                     {f"/{site}/events"})]
        assert any(e["kind"] == "abort" and "engine" in e["cause"] for e in events)


def test_the_udp_data_plane_carries_the_coupling_peer_to_peer(tmp_path):
    signals = ("P_batt_des", "P_eng_dmd", "P_gen", "P_batt")
    ports = "\n".join(f"{s} = {free_port()}" for s in signals)
    cfg = tmp_path / "udp.toml"
    # Ideal rigs: one learning run over a 6-s window then shows what the data plane carries,
    # not how one run's sensor noise and rig variation happen to fall (bench/fidelity.py).
    cfg.write_text('[ilc]\nsignals = ["P_batt_des"]\n[rig]\nideal = true\n'  # local_campaign
                   f'[realtime]\ndata_plane = "udp"\n[realtime.udp_ports]\n{ports}\n')
    proc = subprocess.run(
        [*IDHIL, "campaign", str(cfg), "--realtime", "--window", "0:6", "--iterations", "1",
         "--auto", "--out", str(tmp_path / "o"), "--json"],
        capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    its = result["iterations"]
    assert not any(i["aborted"] for i in its)
    assert its[1]["E_ratio"] < its[0]["E_ratio"]
    root = Path(result["out"])
    delays = [msg["delay_ms"] for _, _, msg in read_messages(
        root / "iter-000" / "battery.mcap", {"/battery/link/P_batt_des/samples"})]
    assert len(delays) > 500 and 55.0 < float(np.median(delays)) < 85.0


def test_the_operator_starts_each_run_and_can_stop_the_campaign(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[ilc]\nsignals = ["P_batt_des"]\n')
    proc = subprocess.run(
        [*IDHIL, "campaign", str(cfg), "--realtime", "--window", "0:3", "--iterations", "2",
         "--out", str(tmp_path / "o"), "--json"],
        input="\nq\n", capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    its = json.loads(proc.stdout)["iterations"]
    assert len(its) == 1 and not its[0]["aborted"]  # Enter ran run 0, q stopped before run 1
    assert proc.stderr.count("Enter to start") == 2
    assert "campaign stopped by the operator" in proc.stderr


def test_a_site_whose_config_differs_refuses_to_arm_and_names_the_keys(tmp_path):
    site_cfg = tmp_path / "site.toml"
    site_cfg.write_text('[campaign]\nname = "refuse"\n[pms]\np_th1_w = 20000.0\n')
    coord_cfg = tmp_path / "coord.toml"
    coord_cfg.write_text('[campaign]\nname = "refuse"\n[run]\nwindow_s = [0.0, 3.0]\n')
    with Broker() as broker, SiteLauncher(site_cfg, broker.url, tmp_path):
        proc = subprocess.run(
            [*IDHIL, "campaign", str(coord_cfg), "--realtime", "--broker", broker.url,
             "--auto", "--iterations", "0", "--out", str(tmp_path / "o")],
            capture_output=True, text=True, timeout=120,
        )
    assert proc.returncode == 2
    assert "refused to arm" in proc.stderr and "pms.p_th1_w" in proc.stderr
    assert "Traceback" not in proc.stderr


def free_block(n: int) -> int:
    """A first port of n consecutive free ones on loopback (the sites' live views)."""
    for _ in range(50):
        base = free_port()
        if base + n > 65536:
            continue
        try:
            with contextlib.ExitStack() as held:
                for port in range(base, base + n):
                    s = held.enter_context(socket.socket())
                    s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
    raise AssertionError(f"no {n} consecutive free ports")


def test_the_live_view_streams_the_recorded_channels_during_a_run_and_progress_is_shown(
        tmp_path):
    cfg_text = config.dumps(config.with_overrides(config.default(), window=(0.0, 8.0)))
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(cfg_text.replace('name = "case-study"', 'name = "rt-live"'))
    base = free_block(3)
    sites = ("vehicle", "engine", "battery")

    async def watch(broker_url: str, coord: subprocess.Popen) -> dict[str, dict]:
        """Connect to every site's live view, see the run's channels advertised and its
        messages arrive while it is under way; slip in a malformed progress message."""
        host, port = broker_url.removeprefix("mqtt://").split(":")
        seen = {}
        async with contextlib.AsyncExitStack() as stack:
            foxes = {}
            for i, site in enumerate(sites):
                for _ in range(100):  # the site processes start their servers
                    try:
                        foxes[site] = await stack.enter_async_context(
                            FoxgloveClient(f"ws://127.0.0.1:{base + i}"))
                        break
                    except OSError:
                        await asyncio.sleep(0.2)
                else:
                    raise AssertionError(f"no live view of {site}")
            for site, fox in foxes.items():
                await fox.until(lambda f=fox, s=site: f"/{s}/clock" in f.topics(), 120.0,
                                f"{site}'s run channels")
            async with aiomqtt.Client(host, int(port)) as mqtt:
                await mqtt.publish("idhil/rt-live/progress/vehicle", b'{"site": "vehicle"}')
            for site, fox in foxes.items():
                await fox.until(lambda f=fox, s=site: {f"/{s}/signals", f"/{s}/clock"} <= {
                    t for t, _, _ in f.received}, 30.0, f"{site}'s messages")
                during = len(fox.received)
                assert coord.poll() is None and fox.topics()  # still under way
                seen[site] = {"advertised": dict(fox.ever_advertised), "during": during,
                              "topics_during": {t for t, _, _ in fox.received}}
        return seen

    with Broker() as broker, SiteLauncher(cfg_file, broker.url, tmp_path, live_port=base):
        coord = subprocess.Popen(
            [*IDHIL, "campaign", str(cfg_file), "--realtime", "--broker", broker.url, "--auto",
             "--iterations", "0", "--out", str(tmp_path), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            seen = asyncio.run(asyncio.wait_for(watch(broker.url, coord), 180))
        finally:
            out, err = coord.communicate(timeout=180)
    assert coord.returncode == 0, err[-3000:]
    assert not json.loads(out)["iterations"][0]["aborted"]
    root = tmp_path / "rt-live"
    for site in sites:
        path = root / "iter-000" / f"{site}.mcap"
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        advertised = seen[site]["advertised"]
        assert set(advertised) == set(schemas), site  # the live view's channels: the file's
        for topic, ch in advertised.items():
            assert ch["schemaName"] == schemas[topic].name
            assert json.loads(ch["schema"]) == json.loads(schemas[topic].data)
        assert seen[site]["during"] > 0 and f"/{site}/signals" in seen[site]["topics_during"]
        assert list(invalid_messages(path)) == [], site
    # the coordinator's line (a line every 10 s off a terminal, the first at once)
    lines = [ln for ln in err.splitlines() if ln.startswith("run 0: step ")]
    assert lines and "late " in lines[0] and "missed " in lines[0] and "lost " in lines[0]
    # the malformed progress message was refused and counted, and the run went on
    realtime = json.loads((root / "iter-000" / "realtime.json").read_text())
    assert realtime["refused_messages"].get("field", 0) >= 1
