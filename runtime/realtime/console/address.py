"""The console's listening address, `[ADDR:]PORT`, as the command line gives it."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

DEFAULT_HOST = "127.0.0.1"  # loopback unless the operator names an interface


@dataclass(frozen=True)
class ConsoleAddress:
    host: str
    port: int

    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"


def parse(text: str) -> ConsoleAddress:
    """`8080`, `127.0.0.1:8080`, `[::1]:8080` or `0.0.0.0:8080`; ValueError naming the
    problem otherwise (the address must be an IP address: a name would resolve to whatever
    the resolver says at start-up)."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.removeprefix("[").removesuffix("]")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"console address '{text}': port '{port_text}' is not a number") \
            from None
    if not 1 <= port <= 65535:
        raise ValueError(f"console address '{text}': port {port} is not in 1..65535")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"console address '{text}': '{host}' is not an IP address") from None
    return ConsoleAddress(host, port)
