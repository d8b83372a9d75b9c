"""A stand-in as a child process (`idhil standin ...`), with the addresses it bound.

For tests, benchmarks and sim-only campaigns that want the rigs' real protocols on real
transports: the stand-in prints one `listening <asked> <bound>` line per listener and then
`ready`; the bound addresses are usable URLs (tcp://HOST:PORT, a pty path,
can://socketcand/HOST:PORT/can0).
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass, field

# A fresh interpreter importing the plant models (scipy.signal) takes 2 s of CPU; on a
# machine loaded well beyond its cores that was 9-17 s of wall time, past the 10 s allowed.
START_TIMEOUT_S = 30.0


@dataclass
class StandinProcess:
    kind: str  # "dyno" or "cycler"
    listen: tuple[str, ...]
    log: str | None = None
    args: tuple[str, ...] = ()  # more `idhil standin` options (--ideal, --seed N)
    proc: subprocess.Popen | None = None
    bound: dict[str, str] = field(default_factory=dict)  # asked URL -> bound address

    def start(self, timeout_s: float = START_TIMEOUT_S) -> StandinProcess:
        cmd = [sys.executable, "-m", "idhil.runtime.cli", "standin", self.kind]
        for url in self.listen:
            cmd += ["--listen", url]
        if self.log:
            cmd += ["--log", self.log]
        cmd += list(self.args)
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        end = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"{self.kind} stand-in exited: {self.proc.poll()}")
            parts = line.split()
            if parts[:1] == ["listening"] and len(parts) >= 3:
                self.bound[parts[1]] = parts[2]
            elif parts[:1] == ["ready"]:
                return self
        # `with` never reaches __exit__ when this raises: end the process here, or it outlives
        # the test that started it.
        self.proc.kill()
        self.proc.wait()
        raise RuntimeError(f"{self.kind} stand-in not ready within {timeout_s:g} s")

    def address(self, prefix: str) -> str:
        """The bound address of the listener whose asked URL starts with prefix."""
        for asked, bound in self.bound.items():
            if asked.startswith(prefix):
                return bound
        raise KeyError(f"{self.kind} stand-in has no {prefix} listener")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> StandinProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
