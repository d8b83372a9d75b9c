"""A real-time campaign across the host bed, set up as three labs and an operator would.

`idhil secure init` makes the CA, the broker's TLS config and each site's credentials with the
broker named by its bed address; each site gets its own config file (the shared campaign plus
its own `[realtime]` credentials), the UDP data plane runs between the site namespaces with
the campaign's data-plane key, mosquitto and the coordinator run in the broker's namespace on
the true clock, and each site process runs on its own wall clock (`SiteClock`).

    with HostBed() as bed:
        camp = BedCampaign(bed, folder, CLOCKS)
        camp.start()                                   # broker, then the three sites
        result = camp.run(["--window", "0:12", "--iterations", "2"])

What a run's records say about the clocks (`step0`, `true_offsets_ms`) is read back from the
sites' metadata in realtime.json: each site stamps step 0 on its wall clock and on
CLOCK_MONOTONIC, which is shared on one kernel, so the difference between the two, against
the same pair of the site on true time in that run (`run_wall_minus_monotonic_ns`), is the
site's true clock offset at that instant.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from idhil.runtime.config.names import SITES
from tests.runtime.realtime.hosts.bed import NODES, HostBed, SiteClock

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]
NAME = "bed"
PORT = 8883
UDP_PORTS = {"P_batt_des": 47001, "P_eng_dmd": 47002, "P_gen": 47003, "P_batt": 47004}
UDP_RECEIVER = {"P_batt_des": "battery", "P_eng_dmd": "engine", "P_gen": "vehicle",
                "P_batt": "vehicle"}
# The labs' clocks: one on time, one 180 ms fast and drifting +40 ppm, one 250 ms slow and
# drifting -30 ppm (a lab PC without NTP); the broker and the operator keep true time.
CLOCKS = {"vehicle": SiteClock(0.0, 0.0), "engine": SiteClock(180.0, 40.0),
          "battery": SiteClock(-250.0, -30.0)}
ONE_CLOCK = {s: SiteClock() for s in SITES}
TRUE_SITE = "vehicle"  # on true time in CLOCKS and ONE_CLOCK alike
CYCLER_URL = "tcp://127.0.0.1:5025"  # the battery lab's own loopback: its rig's LAN
# E over the Internet link's signal, as the one-host agreement test (test_realtime.py).
BASE = '[ilc]\nsignals = ["P_batt_des"]\n'


def _toml_value(v: Any) -> str:
    return json.dumps(v)  # strings and numbers: TOML and JSON agree


@dataclass
class BedCampaign:
    bed: HostBed
    folder: Path
    clocks: dict[str, SiteClock] = field(default_factory=lambda: dict(CLOCKS))
    base: str = BASE
    name: str = NAME
    data_plane: str = "udp"  # or "mqtt": the samples through the broker's namespace
    cycler: bool = False  # the battery lab drives a cycler stand-in on its own loopback

    @property
    def secure(self) -> Path:
        return self.folder / "secure"

    @property
    def out(self) -> Path:
        return self.folder / "out"

    @property
    def broker_url(self) -> str:
        return f"mqtts://{NODES['broker']}:{PORT}"

    def config(self, principal: str) -> Path:
        return self.folder / f"{principal}.toml"

    def prepare(self) -> None:
        """Credentials from `idhil secure init` and one config file per machine."""
        # The broker's user must walk down to its folder (secure init checks it): `folder`
        # is one the caller made for the bed (tempfile.mkdtemp under /tmp), not pytest's
        # private tmp_path.
        self.folder.mkdir(parents=True, exist_ok=True)
        self.folder.chmod(0o755)
        done = subprocess.run(
            [*IDHIL, "secure", "init", str(self.secure), "--campaign", self.name, "--host",
             NODES["broker"], "--bind", NODES["broker"], "--port", str(PORT)],
            capture_output=True, text=True, timeout=60)
        if done.returncode != 0:
            raise RuntimeError(f"secure init failed: {done.stderr.strip()}")
        for principal in (*SITES, "operator"):
            own = tomllib.loads((self.secure / principal / f"{principal}.toml").read_text())
            rt = {**own["realtime"], "data_plane": self.data_plane}
            link_keys = rt.pop("link_keys", {})  # each site's own links' keys only
            lines = [f'[campaign]\nname = "{self.name}"\n', self.base]
            if principal == "battery" and self.cycler:
                lines.append(f'[sites.battery]\ncycler = "{CYCLER_URL}"\n')
            lines.append("[realtime]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in rt.items()]
            lines.append("[realtime.link_keys]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in link_keys.items()]
            lines.append("[realtime.udp_ports]")
            lines += [f"{s} = {p}" for s, p in UDP_PORTS.items()]
            lines.append("[realtime.udp_hosts]")
            lines += [f'{s} = "{NODES[r]}"' for s, r in UDP_RECEIVER.items()]
            self.config(principal).write_text("\n".join(lines) + "\n")

    def start(self) -> None:
        """The broker, then the three sites, each on its own clock."""
        self.prepare()
        self.out.mkdir(exist_ok=True)
        self.bed.spawn("broker", ["mosquitto", "-c",
                                  str(self.secure / "broker" / "mosquitto.conf")],
                       log_file=self.folder / "mosquitto.log")
        self._wait_listening()
        if self.cycler:
            self.bed.spawn("battery", [*IDHIL, "standin", "cycler", "--listen", CYCLER_URL,
                                       "--log", str(self.cycler_log)],
                           log_file=self.folder / "cycler.log")
            self._wait_listening("battery", CYCLER_URL.rsplit("/", 1)[-1])
        for site in SITES:
            self.bed.spawn(site, [*IDHIL, "run", str(self.config(site)), "--site", site,
                                  "--out", str(self.out)],
                           log_file=self.folder / f"{site}.log", clock=self.clocks[site])

    @property
    def cycler_log(self) -> Path:
        return self.folder / "cycler.jsonl"

    def _wait_listening(self, node: str = "vehicle", address: str = "",
                        timeout_s: float = 10.0) -> None:
        """Until a TCP connection from `node` to `address` (default: the broker) works."""
        host, port = (address or f"{NODES['broker']}:{PORT}").rsplit(":", 1)
        probe = f"import socket; socket.create_connection(('{host}', {port}), 0.5).close()"
        end = time.monotonic() + timeout_s
        while self.bed.run(node, [sys.executable, "-c", probe]).returncode != 0:
            if time.monotonic() > end:
                raise RuntimeError(f"nothing listens on {host}:{port} in {node}: "
                                   + self.logs())
            time.sleep(0.1)

    def coordinator(self, args: list[str]) -> subprocess.Popen:
        """`idhil campaign --realtime` on the operator's machine (the broker's namespace)."""
        cmd = ["ip", "netns", "exec", self.bed.ns("broker"), *IDHIL, "campaign",
               str(self.config("operator")), "--realtime", "--auto", "--out", str(self.out),
               "--json", *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ}, start_new_session=True)
        self.bed.procs.append(proc)
        return proc

    def run(self, args: list[str], timeout_s: float = 240.0) -> dict[str, Any]:
        """A whole campaign; its --json result (raises with its stderr if it failed)."""
        proc = self.coordinator(args)
        stdout, stderr = proc.communicate(timeout=timeout_s)
        if proc.returncode != 0:
            raise RuntimeError(f"campaign exited {proc.returncode}: {stderr[-3000:]}\n"
                               + self.logs())
        return json.loads(stdout)

    def run_all(self, args: list[str], timeout_s: float = 240.0) -> dict[str, Any]:
        """Start the broker and the sites, run a whole campaign: its --json result."""
        self.start()
        return self.run(args, timeout_s)

    def logs(self) -> str:
        return "\n".join(f"--- {s}\n" + (self.folder / f"{s}.log").read_text()[-1500:]
                         for s in (*SITES, "mosquitto", "cycler")
                         if (self.folder / f"{s}.log").exists())


def realtime_json(root: Path, m: int) -> dict[str, Any]:
    return json.loads((root / f"iter-{m:03d}" / "realtime.json").read_text())


def run_wall_minus_monotonic_ns(rt: dict[str, Any]) -> int:
    """True time's mapping (wall clock minus CLOCK_MONOTONIC, ns) when run `rt`'s step 0
    began, from the site that keeps true time (the vehicle: `CLOCKS`). Taken from the run,
    not from this process afterwards: the host pauses the VM now and then and steps its
    wall clock against CLOCK_MONOTONIC when it resumes (320 ms between a run and its check
    has been seen), which would show as a false offset of every site."""
    mono, wall = step0(rt)[TRUE_SITE]
    return wall - mono


def step0(rt: dict[str, Any]) -> dict[str, tuple[int, int]]:
    """Per site, (CLOCK_MONOTONIC, its own wall clock) when its step 0 began, ns."""
    return {s: (meta["clock"]["step0_monotonic_ns"], meta["clock"]["step0_wall_ns"])
            for s, meta in rt["sites"].items()}


def true_offsets_ms(rt: dict[str, Any], wall_minus_mono_ns: int) -> dict[str, float]:
    """Each site's true clock offset (its wall clock minus true time) at its step 0, ms."""
    return {s: (wall - (mono + wall_minus_mono_ns)) / 1e6
            for s, (mono, wall) in step0(rt).items()}
