"""The UDP data plane: peer to peer, lowest latency, no broker in the sample path.

Each receiving site binds one UDP port per coupling signal it receives
(`realtime.udp_ports[signal]`, on `realtime.udp_hosts[signal]`, loopback by default); the
sender sends each envelope as one datagram there, from a socket on the host its own inbound
ports are bound to (a socket on loopback cannot send to another machine). The control plane
stays on MQTT. A datagram that is lost, duplicated or reordered by the network is handled like
any other sample: newest by sequence number, malformed ones dropped and counted.

Nothing on a UDP port says who sent a datagram, so with keys (`realtime.link_keys`, one per
link, links.authenticity) every datagram carries an HMAC-SHA256 tag of the envelope made with
its link's key, and one whose tag does not check with the key of the port's signal is refused
and counted before anything reads it. Without keys UDP is allowed on loopback only (config
validation says so).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence

from idhil.runtime.links.authenticity import TAG_BYTES, LinkKeys, read_key, tag
from idhil.runtime.links.data_plane import PlaneBase

__all__ = ["TAG_BYTES", "UdpPlane", "read_key", "tag"]


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, plane: UdpPlane, signal: str) -> None:
        self.plane = plane
        self.signal = signal

    def datagram_received(self, data: bytes, addr: tuple) -> None:  # type: ignore[override]
        self.plane.received(data, time.time_ns(), self.signal)


class UdpPlane(PlaneBase):
    """Receive endpoints for a site's inputs (`inbound`, the signals it receives) and one
    send socket for its outputs."""

    def __init__(self, ports: dict[str, int], hosts: dict[str, str] | None = None,
                 key: bytes | LinkKeys | None = None, inbound: Sequence[str] = ()) -> None:
        super().__init__()
        self.ports = dict(ports)
        self.hosts = dict(hosts or {})
        # One bytes key: the campaign's key for every link (an older `secure init`).
        self.keys = key if isinstance(key, LinkKeys) else LinkKeys(fallback=key)
        self.inbound = tuple(inbound)
        self._refused = 0  # datagrams whose tag did not check
        self._transports: list[asyncio.DatagramTransport] = []
        self._sender: asyncio.DatagramTransport | None = None

    def address(self, signal: str) -> tuple[str, int]:
        if signal not in self.ports:
            raise KeyError(f"realtime.udp_ports has no port for signal {signal}")
        return self.hosts.get(signal, "127.0.0.1"), self.ports[signal]

    async def open(self) -> None:
        """Bind a port for each inbound signal and the socket samples are sent from (on the
        first inbound signal's host: this site's own address)."""
        loop = asyncio.get_running_loop()
        inbound = self.inbound
        for sig in inbound:
            t, _ = await loop.create_datagram_endpoint(
                lambda sig=sig: _Endpoint(self, sig), local_addr=self.address(sig)
            )
            self._transports.append(t)
        own = self.address(inbound[0])[0] if inbound else "0.0.0.0"
        self._sender, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, local_addr=(own, 0)
        )

    def received(self, data: bytes, arrival_ns: int, signal: str) -> None:
        """A datagram on `signal`'s port: delivered if it is that link's sender's."""
        body = self.keys.open(signal, data)
        if body is None:
            self._refused += 1
            return
        self._inbox.deliver(body, arrival_ns)

    @property
    def refused(self) -> int:
        return self._refused

    def send(self, signal: str, payload: bytes) -> None:
        if self._sender is not None:
            self._sender.sendto(self.keys.seal(signal, payload), self.address(signal))

    # drain: PlaneBase's (sendto hands the datagram to the kernel at once)

    async def close(self) -> None:
        for t in self._transports:
            t.close()
        self._transports.clear()
        if self._sender is not None:
            self._sender.close()
            self._sender = None
