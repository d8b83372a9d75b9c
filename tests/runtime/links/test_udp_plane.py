"""The UDP data plane over real loopback sockets: samples authenticated by the campaign's key,
anything else refused and counted before it is read; each site receives on its own ports and
sends from its own address, so the plane works between machines (here two loopback addresses
stand for two hosts)."""

from __future__ import annotations

import asyncio
import socket

import pytest

from idhil.runtime.broker.mosquitto import free_port
from idhil.runtime.links.envelope import Envelope, encode, name_id
from idhil.runtime.links.udp_plane import UdpPlane, read_key, tag

KEY = bytes(range(32))


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sample(value: float) -> bytes:
    return encode(Envelope(name_id("c"), 0, name_id("P_gen"), 1, 1, 0, (value,)))


def test_an_authenticated_sample_arrives_and_a_forged_one_is_refused(run):
    async def scenario():
        port = udp_port()
        rx = UdpPlane({"P_gen": port}, key=KEY, inbound=["P_gen"])
        tx = UdpPlane({"P_gen": port}, key=KEY)
        forger = UdpPlane({"P_gen": port}, key=b"not the campaign's key, at all!!")
        keyless = UdpPlane({"P_gen": port})
        got: list[bytes] = []
        for p in (rx, tx, forger, keyless):
            await p.open()
        rx.attach(lambda payload, t: got.append(payload))
        tx.send("P_gen", sample(1.0))
        forger.send("P_gen", sample(2.0))
        keyless.send("P_gen", sample(3.0))
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.sendto(b"short", ("127.0.0.1", port))
        raw.close()
        await asyncio.sleep(0.2)
        for p in (rx, tx, forger, keyless):
            await p.close()
        return got, rx.refused

    got, refused = run(scenario())
    assert got == [sample(1.0)]
    assert refused == 3


def test_the_tag_covers_every_byte_of_the_envelope():
    body = sample(1.0)
    flipped = bytes([body[0] ^ 1]) + body[1:]
    assert tag(KEY, body) != tag(KEY, flipped) and len(tag(KEY, body)) == 16


def test_a_key_file_is_hex_and_long_enough(tmp_path):
    f = tmp_path / "k"
    f.write_text(KEY.hex() + "\n")
    assert read_key(f) == KEY
    f.write_text("abcd\n")
    with pytest.raises(ValueError, match="too short"):
        read_key(f)
    f.write_text("not hex\n")
    with pytest.raises(ValueError, match="not a hex key"):
        read_key(f)


def test_a_site_sends_from_the_host_its_inbound_ports_are_on(run):
    ports = {"P_batt_des": free_port("127.0.0.2"), "P_batt": free_port("127.0.0.3")}
    hosts = {"P_batt_des": "127.0.0.2", "P_batt": "127.0.0.3"}  # battery's host, vehicle's
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as battery:
        battery.bind(("127.0.0.2", ports["P_batt_des"]))
        battery.settimeout(2.0)

        async def send() -> None:
            async with UdpPlane(ports, hosts, inbound=["P_batt"]) as vehicle:
                vehicle.send("P_batt_des", b"sample")

        run(send())
        payload, (source, _) = battery.recvfrom(100)
    assert payload == b"sample"
    assert source == "127.0.0.3"  # not 127.0.0.1: from there no other machine is reachable
