"""The fault matrix: real mosquitto, real processes, real signals, both rigs as stand-ins.

Every row runs a two-run campaign (run 0 clean, the fault in run 1) and checks the same
four things: the devices reached their safe state within one step of the fault being
detected, no set point outside its limits ever reached a stand-in (their logs say so), the
records are readable, and the faulty run left the learned trajectory as it was.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from idhil.runtime.broker.client import make_client
from idhil.runtime.broker.mosquitto import Broker
from idhil.runtime.realtime.site_launcher import SiteLauncher
from idhil.runtime.records.mcap import read_messages
from idhil.runtime.records.run_record import load_npz
from idhil.sim.engine import RPM
from idhil.sim.standins.process import StandinProcess

pytestmark = pytest.mark.slow  # real-time campaigns: site processes on the wall clock

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]
STEPS = 800  # an 8-s window at 10 ms
DT_NS = 10_000_000


@dataclass
class Rig:
    root: Path
    broker: Broker
    sites: SiteLauncher
    dyno: StandinProcess
    cycler: StandinProcess

    def run_dir(self, m: int) -> Path:
        return self.root / "faulty" / f"iter-{m:03d}"

    def run_under_way(self, m: int) -> bool:
        f = self.run_dir(m) / "battery.mcap"
        return f.exists() and f.stat().st_size > 40_000


def trace(path: Path, fault: Callable[[np.ndarray], None]) -> str:
    """A delay trace for the Internet link: 70 ms, with `fault` applied to run 1's part."""
    d = np.full(2 * STEPS, 70.0)
    fault(d[STEPS:])
    path.write_text("delay_ms\n" + "\n".join("" if np.isnan(x) else f"{x:g}" for x in d) + "\n")
    return str(path)


def run_campaign(tmp: Path, inject: Callable[[Rig], None] | None, delay_trace: str = "",
                 iterations: int = 1, extra: str = "",
                 when: Callable[[Rig], bool] | None = None,
                 cycler_lan: bool = False, trusting: bool = True) -> tuple[Rig, dict]:
    """A campaign of `iterations` + 1 runs on the stand-ins; `inject` runs once `when` holds
    (default: run 1 under way). `extra`: more config TOML. `cycler_lan`: the cycler also
    listens on a TCP port (its LAN interface) beside the site's serial line. `trusting`: the
    rig sites arm over this anonymous broker (realtime.allow_unauthenticated)."""
    cycler_listen = ("serial+pty://", "tcp://127.0.0.1:0") if cycler_lan else ("serial+pty://",)
    logs = {"dyno": tmp / "dyno.jsonl", "cycler": tmp / "cycler.jsonl"}
    with StandinProcess("dyno", ("tcp://127.0.0.1:0", "can+socketcand://127.0.0.1:0"),
                        log=str(logs["dyno"])) as dyno, \
            StandinProcess("cycler", cycler_listen, log=str(logs["cycler"])) as cyc, \
            Broker() as broker:
        net = f'[network.internet]\ntrace = "{delay_trace}"\n' if delay_trace else ""
        # An anonymous broker on loopback: this bed plays outsiders on it (realtime.trust).
        if trusting:
            extra = (extra.replace("[realtime]\n", "[realtime]\nallow_unauthenticated = true\n")
                     if "[realtime]\n" in extra
                     else f"{extra}[realtime]\nallow_unauthenticated = true\n")
        cfg = tmp / "faulty.toml"
        cfg.write_text(
            f'[run]\nwindow_s = [0.0, 8.0]\n[campaign]\nname = "faulty"\n'
            f'[ilc]\nsignals = ["P_batt_des"]\n{net}'
            f'[sites.engine]\ndyno_ak = "{dyno.address("tcp")}"\n'
            f'dyno_can = "{dyno.address("can")}"\n'
            f'[sites.battery]\ncycler = "serial://{cyc.address("serial")}"\n{extra}'
        )
        with SiteLauncher(cfg, broker.url, tmp) as sites:
            rig = Rig(tmp, broker, sites, dyno, cyc)
            coord = subprocess.Popen(
                [*IDHIL, "campaign", str(cfg), "--realtime", "--broker", broker.url, "--auto",
                 "--iterations", str(iterations), "--out", str(tmp), "--json"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )
            try:
                if inject is not None:
                    ready = when or (lambda r: r.run_under_way(1))
                    end = time.time() + 120
                    while not ready(rig) and time.time() < end:
                        time.sleep(0.005)
                    assert ready(rig), "the moment to inject the fault never came"
                    inject(rig)
                try:
                    out, err = coord.communicate(timeout=240)
                except subprocess.TimeoutExpired:
                    raise AssertionError("the campaign did not end") from None
            finally:
                if coord.poll() is None:  # e.g. waiting on a latched e-stop: leave nothing
                    coord.kill()
                    coord.communicate()
    assert coord.returncode == 0, err[-3000:]
    return rig, json.loads(out)


def events(rig: Rig, m: int, site: str) -> list[dict]:
    f = rig.run_dir(m) / f"{site}.mcap"
    return [msg | {"t_ns": t} for _, t, msg in read_messages(f, {f"/{site}/events"})]


def setpoints(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    rows = [r for r in rows if r["name"] == name]
    return np.array([r["t_s"] for r in rows]) * 1e9, np.array([r["value"] for r in rows])


def check_limits(rig: Rig) -> None:
    _, speed = setpoints(rig.root / "dyno.jsonl", "speed_rad_s")
    _, torque = setpoints(rig.root / "dyno.jsonl", "torque_nm")
    _, current = setpoints(rig.root / "cycler.jsonl", "current_a")
    assert speed.size > 500 and current.size > 500
    assert 750 * RPM - 1e-6 <= speed.min() and speed.max() <= 3000 * RPM + 1e-6
    assert 0.0 <= torque.min() and torque.max() <= 880.0 + 1e-6
    assert -30.0 - 1e-6 <= current.min() and current.max() <= 120.0 + 1e-6


def check_safe_within_a_step(rig: Rig, site: str, log: str, name: str) -> None:
    """After the fault was detected the device got its safe value within one step (plus the
    exchange itself; one command already on its way may land first), and only that."""
    evs = events(rig, 1, site)
    detected = [e for e in evs if e["kind"] in ("trip", "estop", "abort")]
    assert detected, evs
    t_detect = min(e["t_ns"] for e in detected)
    t, v = setpoints(rig.root / log, name)
    after = np.flatnonzero(t >= t_detect - 1e6)
    assert after.size, f"no set point reached the {log} stand-in after the detection"
    safe = after[v[after] == 0.0]
    assert safe.size, (name, v[after][:5])
    first = safe[0]
    assert first - after[0] <= 1, (name, v[after][:5])  # at most the one in flight before it
    # Across processes on a loaded 2-core machine; the README table gives what was measured
    # (bench/faults.py runs this matrix and collects the figures recorded here).
    record_time(site, log, (t[first] - t_detect) / 1e6)
    assert t[first] - t_detect <= 0.5e9
    assert np.all(v[first:] == 0.0), (name, v[first:][v[first:] != 0.0][:5])


def record_time(site: str, device_log: str, ms: float) -> None:
    """Append a measured time to the safe state for bench/faults.py (when it asks)."""
    out = os.environ.get("IDHIL_FAULT_TIMES")
    if out:
        row = os.environ.get("PYTEST_CURRENT_TEST", "?").split("::")[-1].split(" ")[0]
        with open(out, "a", encoding="utf-8") as f:
            f.write(json.dumps({"row": row, "site": site, "device": device_log.split(".")[0],
                                "ms": ms}) + "\n")


def check_unchanged_and_readable(rig: Rig, result: dict) -> None:
    its = result["iterations"]
    assert [i["aborted"] for i in its] == [False, True], its
    for site in ("vehicle", "engine", "battery"):
        # Every site recorded run 1, a killed one up to its last flush.
        f = rig.run_dir(1) / f"{site}.mcap"
        assert any(True for _ in read_messages(f, {f"/{site}/signals"})), f
    load_npz(rig.run_dir(1) / "coupling.npz")
    with np.load(rig.run_dir(1) / "feedforward.npz") as applied, \
            np.load(rig.run_dir(1) / "learner.npz") as learned:
        # After an aborted run the learner holds exactly what it applied in it.
        assert np.array_equal(applied["P_batt_des/c_hat"], learned["P_batt_des/law/c_hat"])


@pytest.mark.timeout(400)
def test_broker_killed_and_restarted_mid_run(tmp_path):
    def inject(rig: Rig) -> None:
        rig.broker.kill()
        time.sleep(1.0)
        rig.broker.start()

    rig, result = run_campaign(tmp_path, inject)
    check_unchanged_and_readable(rig, result)
    assert "broker" in result["iterations"][1]["reason"] or "vanished" in \
        result["iterations"][1]["reason"]
    check_limits(rig)
    check_safe_within_a_step(rig, "battery", "cycler.jsonl", "current_a")
    check_safe_within_a_step(rig, "engine", "dyno.jsonl", "torque_nm")


@pytest.mark.parametrize(
    ("row", "fault"),
    [
        ("link cut for 3 s", lambda d: d.__setitem__(slice(200, 500), np.nan)),
        ("delay spike of 2 s", lambda d: d.__setitem__(slice(200, 400), 2000.0)),
    ],
)
def test_the_internet_link_failing(tmp_path, row, fault):
    rig, result = run_campaign(tmp_path, None, trace(tmp_path / "trace.csv", fault))
    check_unchanged_and_readable(rig, result)
    assert "trip" in result["iterations"][1]["reason"]
    check_limits(rig)
    check_safe_within_a_step(rig, "battery", "cycler.jsonl", "current_a")
    kinds = [e["kind"] for e in events(rig, 1, "battery")]
    assert kinds.index("hold") < kinds.index("ramp") < kinds.index("trip")


def burst_loss(d: np.ndarray) -> None:
    for start in range(0, d.size, 250):  # 20 % of the samples, in bursts of 50
        d[start : start + 50] = np.nan


def test_twenty_percent_burst_loss(tmp_path):
    rig, result = run_campaign(tmp_path, None, trace(tmp_path / "trace.csv", burst_loss))
    check_unchanged_and_readable(rig, result)
    assert "lost 2" in result["iterations"][1]["reason"]  # degraded: about 20 % lost
    check_limits(rig)
    # Judged by the coordinator after every site had closed its file: each file says so.
    check_verdict_ends_every_mcap(rig, 1, "degraded", result["iterations"][1]["reason"])


def check_verdict_ends_every_mcap(rig: Rig, m: int, outcome: str, reason: str) -> None:
    """Read with the mcap reader: each site's file of run m ends with the coordinator's
    verdict, as a foxglove.Log and as the metadata record idhil.verdict."""
    for site in ("vehicle", "engine", "battery"):
        with (rig.run_dir(m) / f"{site}.mcap").open("rb") as f:
            reader = make_reader(f)
            last = list(reader.iter_messages(topics=[f"/{site}/events"]))[-1]
            verdict = {md.name: md.metadata for md in reader.iter_metadata()}["idhil.verdict"]
        log = json.loads(last[2].data)
        assert last[0].name == "foxglove.Log" and log["kind"] == outcome, log
        assert reason in log["message"] and "the coordinator's verdict" in log["message"]
        assert verdict["outcome"] == outcome and verdict["reason"] == reason


def test_a_stand_in_device_raising_an_error(tmp_path):
    def inject(rig: Rig) -> None:
        assert rig.cycler.proc is not None
        os.kill(rig.cycler.proc.pid, signal.SIGUSR1)

    rig, result = run_campaign(tmp_path, inject)
    check_unchanged_and_readable(rig, result)
    assert "device error" in result["iterations"][1]["reason"]
    check_limits(rig)
    check_safe_within_a_step(rig, "battery", "cycler.jsonl", "current_a")


def test_the_pseudo_terminal_closed_under_the_cycler_driver(tmp_path):
    def inject(rig: Rig) -> None:
        assert rig.cycler.proc is not None
        os.kill(rig.cycler.proc.pid, signal.SIGKILL)  # the pty's far end vanishes

    rig, result = run_campaign(tmp_path, inject)
    check_unchanged_and_readable(rig, result)
    evs = events(rig, 1, "battery")
    # Seen either as the driver's error or, while it still retries, as missing readbacks.
    assert any(e["kind"] == "trip" and ("device error" in e["cause"] or "heartbeat" in
                                        e["cause"]) for e in evs), evs
    assert any(e["kind"] == "safe_state" for e in evs)  # attempted, and its report kept
    check_safe_within_a_step(rig, "engine", "dyno.jsonl", "torque_nm")
    # Trip first: the others were told before the battery site worked on its dead device
    # (which takes seconds of retries), so the engine was safe long before that ended.
    told = min(e["t_ns"] for e in evs if e["kind"] == "announced")
    safe = next(e for e in evs if e["kind"] == "safe_state")
    assert told <= safe["started_ns"]
    t, torque = setpoints(rig.root / "dyno.jsonl", "torque_nm")
    trip = min(e["t_ns"] for e in evs if e["kind"] == "trip")
    engine_safe = t[(t >= trip) & (torque == 0.0)][0]
    record_time("engine (after the battery's trip)", "dyno.jsonl", (engine_safe - trip) / 1e6)
    assert engine_safe - trip < 1.0e9, (engine_safe - trip) / 1e9


@pytest.mark.parametrize(("site", "sig"), [("vehicle", signal.SIGKILL),
                                           ("vehicle", signal.SIGTERM),
                                           ("battery", signal.SIGTERM)])
def test_a_site_killed(tmp_path, site, sig):
    def inject(rig: Rig) -> None:
        rig.sites.procs[site].send_signal(sig)

    rig, result = run_campaign(tmp_path, inject)
    check_unchanged_and_readable(rig, result)
    assert site in result["iterations"][1]["reason"]
    check_limits(rig)
    # A site told to stop puts its own device in its safe state; the others follow the abort.
    check_safe_within_a_step(rig, "battery", "cycler.jsonl", "current_a")
    check_safe_within_a_step(rig, "engine", "dyno.jsonl", "torque_nm")
    if sig == signal.SIGKILL:  # its file up to the last flush is readable
        ks = [m["k"] for _, _, m in read_messages(rig.run_dir(1) / "vehicle.mcap",
                                                  {"/vehicle/signals"})]
        assert len(ks) > 50 and ks == list(range(len(ks)))


def test_a_frozen_device_trips_its_site_and_the_others_follow(tmp_path):
    """The cycler stops answering mid-run (its process stopped, the line stays open): the
    exchange times out, the battery site trips and tells the others, and the engine's dyno
    is at its safe set point within a second of the freeze."""
    frozen: list[int] = []

    def inject(rig: Rig) -> None:
        assert rig.cycler.proc is not None
        frozen.append(time.time_ns())
        os.kill(rig.cycler.proc.pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(rig.cycler.proc.pid, signal.SIGCONT)  # the stand-in must end cleanly

    rig, result = run_campaign(tmp_path, inject)
    check_unchanged_and_readable(rig, result)
    assert "battery" in result["iterations"][1]["reason"]
    evs = events(rig, 1, "battery")
    assert any(e["kind"] == "trip" for e in evs), evs
    check_limits(rig)
    t, torque = setpoints(rig.root / "dyno.jsonl", "torque_nm")
    engine_safe = t[(t >= frozen[0]) & (torque == 0.0)][0]
    record_time("engine (after the cycler froze)", "dyno.jsonl", (engine_safe - frozen[0]) / 1e6)
    assert engine_safe - frozen[0] < 1.0e9, (engine_safe - frozen[0]) / 1e9
    assert np.all(torque[t > engine_safe] == 0.0)


def test_a_pulled_link_ends_the_run_on_the_other_sites_within_the_stale_bound(tmp_path):
    """The battery lab falls silent mid-run (its site process stopped: nothing leaves the lab
    and its broker session stays open, as with a cable pulled at the lab's router): the
    vehicle, receiving nothing from it for run.abort_stale_s (2 s), aborts at once and says
    so; the engine's dyno is at its safe set point <= 0.5 s after that bound, while the
    battery lab is still silent."""
    pulled: list[int] = []
    back: list[int] = []

    def inject(rig: Rig) -> None:
        battery = rig.sites.procs["battery"]
        pulled.append(time.time_ns())
        battery.send_signal(signal.SIGSTOP)
        try:
            time.sleep(3.5)
        finally:
            back.append(time.time_ns())
            battery.send_signal(signal.SIGCONT)

    rig, result = run_campaign(tmp_path, inject)
    its = result["iterations"]
    assert [i["aborted"] for i in its] == [False, True], its
    assert "partner lost: link P_batt: nothing fresh from battery" in its[1]["reason"], its
    check_limits(rig)
    t, torque = setpoints(rig.root / "dyno.jsonl", "torque_nm")
    engine_safe = t[(t >= pulled[0]) & (torque == 0.0)][0]
    after_bound_ms = (engine_safe - pulled[0]) / 1e6 - 2000.0
    record_time("engine (after the stale bound)", "dyno.jsonl", after_bound_ms)
    assert engine_safe < back[0]  # while the link was still down
    assert after_bound_ms <= 500.0, after_bound_ms
    assert np.all(torque[t > engine_safe] == 0.0)
    lost = [e for e in events(rig, 1, "vehicle") if e["kind"] == "abort"]
    assert lost and lost[0]["cause"].startswith("partner lost"), lost


def test_an_emergency_stop_from_the_operator(tmp_path):
    def inject(rig: Rig) -> None:
        subprocess.run([*IDHIL, "estop", "--broker", rig.broker.url, "--campaign", "faulty",
                        "--reason", "test"], check=True, capture_output=True, timeout=30)

    rig, result = run_campaign(tmp_path, inject)
    check_unchanged_and_readable(rig, result)
    assert "emergency stop" in result["iterations"][1]["reason"]
    check_limits(rig)
    check_safe_within_a_step(rig, "battery", "cycler.jsonl", "current_a")
    check_safe_within_a_step(rig, "engine", "dyno.jsonl", "torque_nm")
    assert any(e["kind"] == "estop" for e in events(rig, 1, "battery"))


# --- hostile messages, the e-stop latch, forged samples (issue: safe with real rigs) ---------


def publish(url: str, messages: list[tuple[str, bytes]]) -> None:
    """Publish on the campaign's (anonymous, sim-only) broker as an outsider would."""
    import asyncio

    async def send() -> None:
        async with make_client(url, f"outsider-{time.time_ns()}") as c:
            for topic, payload in messages:
                await c.publish(topic, payload, qos=1)

    asyncio.run(send())


def site_drops(rig: Rig, m: int) -> dict[str, dict[str, int]]:
    meta = json.loads((rig.run_dir(m) / "realtime.json").read_text())["sites"]
    return {s: d["drops"] for s, d in meta.items()}


HOSTILE = [b"[1]", b"null", b"\xff\xfe", b'{"cmd": ["arm"]}', b'{"cmd": "arm", "iteration": "1"}',
           b'{"by": 1}', b"{" * 100_000]


def test_malformed_control_and_estop_messages_are_refused_and_the_run_goes_on(tmp_path):
    def inject(rig: Rig) -> None:
        topics = ("idhil/faulty/control", "idhil/faulty/estop/operator",
                  "idhil/faulty/estop/battery", "idhil/faulty/clear")
        publish(rig.broker.url, [(t, m) for t in topics for m in HOSTILE])

    rig, result = run_campaign(tmp_path, inject)
    its = result["iterations"]
    assert [i["aborted"] for i in its] == [False, False], its  # no site crashed, none stopped
    drops = site_drops(rig, 1)
    for site in ("vehicle", "engine", "battery"):
        refused = sum(v for k, v in drops[site].items() if k.startswith("message:"))
        assert refused == 4 * len(HOSTILE), (site, drops[site])
    coordinator = json.loads((rig.run_dir(1) / "realtime.json").read_text())["refused_messages"]
    assert sum(coordinator.values()) >= 3 * len(HOSTILE)  # the e-stop and clear ones it reads
    check_limits(rig)


def test_the_emergency_stop_latches_until_the_operator_clears_it(tmp_path):
    cleared_at: list[float] = []

    def inject(rig: Rig) -> None:
        subprocess.run([*IDHIL, "estop", "--broker", rig.broker.url, "--campaign", "faulty",
                        "--reason", "latch test"], check=True, capture_output=True, timeout=30)
        time.sleep(4.0)  # an --auto coordinator must not start run 2 meanwhile
        assert not (rig.run_dir(2) / "battery.mcap").exists()
        cleared_at.append(time.time())
        subprocess.run([*IDHIL, "estop", "--broker", rig.broker.url, "--campaign", "faulty",
                        "--clear"], check=True, capture_output=True, timeout=30)

    rig, result = run_campaign(tmp_path, inject, iterations=2)
    its = result["iterations"]
    assert [i["aborted"] for i in its] == [False, True, False], its
    assert "emergency stop" in its[1]["reason"]
    t, current = setpoints(rig.root / "cycler.jsonl", "current_a")
    stopped = min(e["t_ns"] for e in events(rig, 1, "battery") if e["kind"] == "estop")
    # between the e-stop and the clear, only the safe value reached the cycler
    between = (t > stopped + 0.2e9) & (t < cleared_at[0] * 1e9)
    assert np.all(current[between] == 0.0)
    check_limits(rig)


def output_switched_on(rig: Rig, times: int) -> bool:
    """The cycler's output has been switched on `times` times (each run readies it once)."""
    f = rig.root / "cycler.jsonl"
    if not f.exists():
        return False
    rows = [json.loads(x) for x in f.read_text().splitlines() if '"output"' in x]
    return sum(1 for r in rows if r["value"] == 1.0 and r.get("accepted", True)) >= times


def test_an_emergency_stop_while_the_devices_are_readied_is_honoured(tmp_path):
    # Published from here, as `idhil estop` publishes it: the readying window is shorter than
    # a fresh interpreter's start on a loaded machine (the command is timed in its own test).
    def inject(rig: Rig) -> None:
        msg = json.dumps({"by": "operator@test", "reason": "while arming",
                          "t_ns": time.time_ns()}).encode()
        publish(rig.broker.url, [("idhil/faulty/estop/operator", msg)])

    pressed: list[float] = []

    def press(rig: Rig) -> None:
        pressed.append(time.time())
        inject(rig)

    rig, result = run_campaign(tmp_path, press, when=lambda r: output_switched_on(r, 2))
    its = result["iterations"]
    assert its[1]["aborted"] and "emergency stop" in its[1]["reason"], its
    check_limits(rig)
    # Nothing switched on after the latch (the e-stop reaches the site within a second).
    rows = [json.loads(x) for x in (rig.root / "cycler.jsonl").read_text().splitlines()]
    on = [r["t_s"] for r in rows if r["name"] == "output" and r["value"] == 1.0
          and r["accepted"]]
    assert not [x for x in on if x > pressed[0] + 1.0], (on, pressed)
    # The cycler ends off and the dyno idle: nothing but safe values after the e-stop.
    _, current = setpoints(rig.root / "cycler.jsonl", "current_a")
    _, torque = setpoints(rig.root / "dyno.jsonl", "torque_nm")
    assert current[-1] == 0.0 and torque[-1] == 0.0
    f = rig.run_dir(1) / "battery.mcap"
    ran = [m["k"] for _, _, m in read_messages(f, {"/battery/signals"})] if f.exists() else []
    assert len(ran) <= 2  # stopped before, or within a step of, its first step


FORGED_W = 1234.5  # a plausible battery power demand, W, that no genuine run sends exactly


def forged(step: int, seq: int, value: float) -> bytes:
    from idhil.runtime.links.envelope import Envelope, encode, name_id

    return encode(Envelope(name_id("faulty"), 1, name_id("P_batt_des"), seq, step,
                           time.time_ns(), (value, value)))  # the demand and its forecast


def test_a_forged_sample_over_mqtt_is_refused_and_the_link_stays_live(tmp_path):
    def inject(rig: Rig) -> None:
        topic = "idhil/faulty/data/P_batt_des"
        publish(rig.broker.url, [(topic, forged(2**62, 2**64 - 1, 500e3)),  # issue 10
                                 (topic, forged(1, 1, 1e12)),               # out of range
                                 (topic, forged(5, 5000, 1e3))])            # seq beyond step

    rig, result = run_campaign(tmp_path, inject)
    its = result["iterations"]
    # The forgery changed nothing held, but someone forges: the run is not learned from.
    assert its[1]["aborted"] and "no genuine sender" in its[1]["reason"], its
    drops = site_drops(rig, 1)["battery"]
    assert (drops.get("step_window"), drops.get("range"), drops.get("seq_window")) == (1, 1, 1)
    c, _ = load_npz(rig.run_dir(1) / "coupling.npz")
    assert np.max(np.abs(c["P_batt_des"]["receiver"])) < 400e3  # never held


def test_plausible_forged_samples_for_every_step_barely_hold_and_are_not_learned_from(
        tmp_path):
    # Issue 24: without keys a plausible value tagged a few steps ahead won in every step.
    def inject(rig: Rig) -> None:
        import asyncio

        async def burst() -> None:  # QoS 0, not awaited one by one: all within ~0.1 s
            async with make_client(rig.broker.url, f"outsider-{time.time_ns()}") as c:
                await asyncio.gather(*(c.publish("idhil/faulty/data/P_batt_des",
                                                 forged(k, k, FORGED_W)) for k in range(STEPS)))

        asyncio.run(burst())

    rig, result = run_campaign(tmp_path, inject)
    its = result["iterations"]
    assert its[1]["aborted"] and "no genuine sender" in its[1]["reason"], its
    drops = site_drops(rig, 1)["battery"]
    assert drops.get("conflict", 0) + drops.get("step_window", 0) >= STEPS // 2, drops
    c, _ = load_npz(rig.run_dir(1) / "coupling.npz")
    held = int(np.sum(c["P_batt_des"]["receiver"] == FORGED_W))
    # At most the genuine sample's delay plus the clock allowance, once (was every step).
    assert held <= 16, held
    check_limits(rig)


def link_keys(tmp: Path) -> str:
    """[realtime.link_keys]: a key per link, in files (one config serves all three sites)."""
    lines = ["[realtime.link_keys]"]
    for sig in ("P_batt_des", "P_eng_dmd", "P_gen", "P_batt"):
        (tmp / f"{sig}.key").write_text(os.urandom(32).hex() + "\n")
        lines.append(f'{sig} = "{tmp / f"{sig}.key"}"')
    return "\n".join(lines) + "\n"


def test_over_mqtt_with_link_keys_another_links_key_forges_nothing(tmp_path):
    from idhil.runtime.links.authenticity import tag

    keys = link_keys(tmp_path)
    engine_key = bytes.fromhex((tmp_path / "P_eng_dmd.key").read_text().strip())

    def inject(rig: Rig) -> None:
        topic = "idhil/faulty/data/P_batt_des"
        sample = forged(400, 400, FORGED_W)
        publish(rig.broker.url, [(topic, sample), (topic, sample + tag(engine_key, sample)),
                                 (topic, sample + b"\0" * 16)])

    rig, result = run_campaign(tmp_path, inject, extra=keys)
    its = result["iterations"]
    assert not its[1]["aborted"], its  # refused before anything read them: learned as usual
    assert site_drops(rig, 1)["battery"].get("unauthenticated") == 3
    c, _ = load_npz(rig.run_dir(1) / "coupling.npz")
    assert not np.any(c["P_batt_des"]["receiver"] == FORGED_W)


def test_a_rig_is_not_armed_over_an_anonymous_broker(tmp_path):
    with pytest.raises(AssertionError, match="a rig is not armed over the control plane"):
        run_campaign(tmp_path, None, iterations=0, trusting=False)


def test_a_forged_sample_over_udp_is_refused_before_anything_reads_it(tmp_path):
    import socket

    ports = {}
    for sig in ("P_batt_des", "P_eng_dmd", "P_gen", "P_batt"):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
            sk.bind(("127.0.0.1", 0))
            ports[sig] = sk.getsockname()[1]
    from idhil.runtime.links.authenticity import tag

    extra = ('[realtime]\ndata_plane = "udp"\n[realtime.udp_ports]\n'
             + "".join(f"{s} = {p}\n" for s, p in ports.items()) + link_keys(tmp_path))
    engine_key = bytes.fromhex((tmp_path / "P_eng_dmd.key").read_text().strip())

    def inject(rig: Rig) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
            sample = forged(300, 300, 1e3)
            for payload in (forged(2**62, 2**64 - 1, 500e3), sample, sample + b"\0" * 16,
                            sample + tag(engine_key, sample)):  # the engine lab's key
                sk.sendto(payload, ("127.0.0.1", ports["P_batt_des"]))

    rig, result = run_campaign(tmp_path, inject, extra=extra)
    its = result["iterations"]
    assert not its[1]["aborted"], its  # the authenticated samples kept the link live
    assert site_drops(rig, 1)["battery"].get("unauthenticated") == 4


def test_a_second_client_asking_the_cycler_for_control_mid_run_is_refused(tmp_path):
    """Single master: while the battery site holds the cycler's remote control over its
    serial line, a second client on the cycler's LAN port may read but not control it: each
    control command gets the instrument's own -203 and the run goes on under the site."""
    import socket
    from urllib.parse import urlsplit

    control = ("SYST:REM", "SYST:LOC", "OUTP OFF", "SOUR:CURR 3.21", "*RST", "SYST:LOCK:REL")
    answers: dict[str, bytes] = {}

    def inject(rig: Rig) -> None:
        url = urlsplit(rig.cycler.address("tcp"))
        with socket.create_connection((url.hostname, url.port), timeout=5) as sk, \
                sk.makefile("rwb") as f:
            for line in (*control, "MEAS:CURR?"):
                f.write(line.encode() + b"\n" + (b"" if "?" in line else b"SYST:ERR?\n"))
                f.flush()
                answers[line] = f.readline()

    rig, result = run_campaign(tmp_path, inject, cycler_lan=True)
    its = result["iterations"]
    assert [i["aborted"] for i in its] == [False, False], its  # the site kept control
    for line in control:
        assert answers[line].startswith(b"-203,"), (line, answers[line])
    float(answers["MEAS:CURR?"])  # reading stays open to all
    rows = [json.loads(x) for x in (rig.root / "cycler.jsonl").read_text().splitlines()]
    theirs = [r for r in rows if r["name"] == "current_a" and r["value"] == 3.21]
    assert theirs and not any(r["accepted"] for r in theirs)
    check_limits(rig)


def test_a_site_that_answers_no_clock_ping_is_not_armed(tmp_path):
    """A site frozen between runs (SIGSTOP: its retained status still says idle) answers
    none of the coordinator's clock pings: the next run is not armed (the site would take the
    start instant in its own clock, off by its unknown offset); the campaign ends in one line
    naming it, exit 2, with run 0 recorded and the devices at rest."""
    with StandinProcess("dyno", ("tcp://127.0.0.1:0", "can+socketcand://127.0.0.1:0")) as dyno, \
            StandinProcess("cycler", ("serial+pty://",),
                           log=str(tmp_path / "cycler.jsonl")) as cyc, Broker() as broker:
        cfg = tmp_path / "faulty.toml"
        cfg.write_text(
            f'[run]\nwindow_s = [0.0, 4.0]\n[campaign]\nname = "faulty"\n'
            f'[ilc]\nsignals = ["P_batt_des"]\n'
            # The test's anonymous broker on loopback: rigs may arm over it (realtime.trust).
            f'[realtime]\nallow_unauthenticated = true\n'
            f'[sites.engine]\ndyno_ak = "{dyno.address("tcp")}"\n'
            f'dyno_can = "{dyno.address("can")}"\n'
            f'[sites.battery]\ncycler = "serial://{cyc.address("serial")}"\n')
        with SiteLauncher(cfg, broker.url, tmp_path) as sites:
            coord = subprocess.Popen(
                [*IDHIL, "campaign", str(cfg), "--realtime", "--broker", broker.url,
                 "--iterations", "1", "--out", str(tmp_path), "--json"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            battery = sites.procs["battery"]
            try:
                assert coord.stdin is not None
                coord.stdin.write("\n")  # run 0
                coord.stdin.flush()
                done = tmp_path / "faulty" / "iter-000" / "summary.json"
                end = time.time() + 120
                while not done.exists() and time.time() < end:
                    time.sleep(0.05)
                assert done.exists(), "run 0 never ended"
                time.sleep(1.0)  # the coordinator waits at the prompt for run 1
                battery.send_signal(signal.SIGSTOP)
                coord.stdin.write("\n")  # run 1: the battery site cannot answer
                coord.stdin.flush()
                _, err = coord.communicate(timeout=120)
            finally:
                battery.send_signal(signal.SIGCONT)
                if coord.poll() is None:
                    coord.kill()
                    coord.communicate()
    assert coord.returncode == 2, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "run 1 not armed" in last and "battery answered none of the clock pings" in last
    assert "Traceback" not in err
    assert not (tmp_path / "faulty" / "iter-001" / "battery.mcap").exists()
    _, current = setpoints(tmp_path / "cycler.jsonl", "current_a")
    assert current.size > 100 and current[-1] == 0.0  # run 0's end left the cell at rest
