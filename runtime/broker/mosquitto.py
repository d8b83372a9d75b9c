"""A private mosquitto broker on a free loopback port (sim-only real-time mode and tests).

Mosquitto is the broker of record on site and in CI; this starts one as a child process with
a minimal config: one listener on 127.0.0.1, no persistence, and either anonymous access (the
sim-only default) or a given config file (e.g. the TLS/ACL one `idhil secure init` writes).
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from idhil.bridges.errors import UserError


class BrokerError(UserError, RuntimeError):
    """The broker could not be started or reached; the message says why."""


def mosquitto_binary() -> str:
    places = (shutil.which("mosquitto"), "/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto")
    for candidate in places:
        if candidate and Path(candidate).is_file():
            return candidate
    raise BrokerError("mosquitto is not installed (apt-get install mosquitto; `make test` does)")


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_for_port(host: str, port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.02)
    raise BrokerError(f"mosquitto did not open {host}:{port} within {timeout_s:g} s")


@dataclass
class Broker:
    """A running mosquitto; use as a context manager. `url` is mqtt://127.0.0.1:PORT."""

    port: int = 0
    config_text: str | None = None
    host: str = "127.0.0.1"
    proc: subprocess.Popen | None = field(default=None, repr=False)
    _dir: tempfile.TemporaryDirectory | None = field(default=None, repr=False)

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"

    def start(self) -> Broker:
        self.port = self.port or free_port(self.host)
        self._dir = tempfile.TemporaryDirectory(prefix="idhil-mosquitto-")
        conf = Path(self._dir.name) / "mosquitto.conf"
        text = self.config_text or (
            f"listener {self.port} {self.host}\nallow_anonymous true\npersistence false\n"
            "max_queued_messages 100000\n"
            # Nagle off towards clients too: a coupling sample must not wait for the next.
            "set_tcp_nodelay true\n"
        )
        conf.write_text(text, encoding="utf-8")
        log = open(Path(self._dir.name) / "mosquitto.log", "wb")  # noqa: SIM115
        self.proc = subprocess.Popen([mosquitto_binary(), "-c", str(conf)], stdout=log,
                                     stderr=subprocess.STDOUT)
        try:
            wait_for_port(self.host, self.port, 5.0)
        except BrokerError:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def kill(self) -> None:
        """Stop at once, as a crash would (fault tests)."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def __enter__(self) -> Broker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._dir is not None:
            self._dir.cleanup()
