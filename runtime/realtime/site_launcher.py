"""Start the three site processes locally (the sim-only real-time mode and tests)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from idhil.runtime.config.names import SITES


@dataclass
class SiteLauncher:
    config: Path
    broker: str
    out: Path
    sites: tuple[str, ...] = SITES
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    live_port: int | None = None  # live views on live_port, live_port + 1, ... in SITES order
    configs: dict[str, Path] = field(default_factory=dict)  # a site's own config, if not `config`

    def live_ports(self) -> dict[str, int]:
        if self.live_port is None:
            return {}
        return {s: self.live_port + SITES.index(s) for s in self.sites}

    def live_urls(self, host: str) -> dict[str, str]:
        return {s: f"ws://{host}:{port}" for s, port in self.live_ports().items()}

    def command(self, site: str) -> list[str]:
        config = self.configs.get(site, self.config)
        cmd = [sys.executable, "-m", "idhil.runtime.cli", "run", str(config), "--site", site,
               "--broker", self.broker, "--out", str(self.out)]
        port = self.live_ports().get(site)
        return cmd if port is None else [*cmd, "--live", str(port)]

    def start(self, site: str) -> subprocess.Popen:
        cmd = self.command(site)
        log = open(self.out / f".{site}.log", "ab")  # noqa: SIM115 - lives as long as the process
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        self.procs[site] = proc
        return proc

    def __enter__(self) -> SiteLauncher:
        self.out.mkdir(parents=True, exist_ok=True)
        for s in self.sites:
            self.start(s)
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
