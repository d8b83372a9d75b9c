"""A private mosquitto broker on a free loopback port (sim-only real-time mode and tests).

Mosquitto is the broker of record on site and in CI; this starts one as a child process with
a minimal config: one listener on 127.0.0.1, no persistence, and either anonymous access (tests
that play an outsider), the campaign's own credentials and ACL (`auth`, broker.credentials:
what sim-only `--realtime` starts) or a given config file (e.g. the TLS/ACL one `idhil secure
init` writes).
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from idhil.bridges.errors import UserError

if TYPE_CHECKING:
    from idhil.runtime.broker.credentials import Credentials


BROKER_USER = "mosquitto"  # whom mosquitto drops to when started as root (its `user` default)



class BrokerError(UserError, RuntimeError):
    """The broker could not be started or reached; the message says why."""


def mosquitto_binary() -> str:
    places = (shutil.which("mosquitto"), "/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto")
    for candidate in places:
        if candidate and Path(candidate).is_file():
            return candidate
    raise BrokerError("mosquitto is not installed (apt-get install mosquitto; `make test` does)")


def broker_owner() -> tuple[int, int] | None:
    """(uid, gid) that files mosquitto reads after start must belong to, or None to keep them
    ours. Started as root, mosquitto drops to the user `mosquitto` (its `user` default) before
    it reads its password file, key and ACL (2.0.11 exits when it cannot open them); run as
    anyone else, it runs as that same user."""
    if os.geteuid() != 0:
        return None
    try:
        entry = pwd.getpwnam(BROKER_USER)
    except KeyError:
        return None
    return entry.pw_uid, entry.pw_gid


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
    auth: Credentials | None = None  # None: anonymous clients may do anything
    proc: subprocess.Popen | None = field(default=None, repr=False)
    _dir: tempfile.TemporaryDirectory | None = field(default=None, repr=False)

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"

    def start(self) -> Broker:
        self.port = self.port or free_port(self.host)
        self._dir = tempfile.TemporaryDirectory(prefix="idhil-mosquitto-")
        conf = Path(self._dir.name) / "mosquitto.conf"
        access = self._access(Path(self._dir.name)) if self.auth else "allow_anonymous true\n"
        text = self.config_text or (
            f"listener {self.port} {self.host}\n{access}persistence false\n"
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

    def _access(self, folder: Path) -> str:
        """Write the password file and ACL of `auth` where the broker can read them; the
        config lines that require them."""
        assert self.auth is not None
        files = {"passwords": self.auth.password_db, "acl": self.auth.acl}
        for name, text in files.items():
            (folder / name).write_text(text, encoding="utf-8")
            (folder / name).chmod(0o600)
        owner = broker_owner()
        if owner is not None:  # started as root, mosquitto reads them as its own user
            for path in (folder, *(folder / n for n in files)):
                os.chown(path, *owner)
        return (f"allow_anonymous false\npassword_file {folder / 'passwords'}\n"
                f"acl_file {folder / 'acl'}\n")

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
