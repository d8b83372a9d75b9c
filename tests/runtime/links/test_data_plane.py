"""The data plane's contract, the same for every plane: a lifecycle (open/close, or `async
with`), the broker topics it needs (none for a plane that does not ride on the broker), and
what it refused; so that no site asks which plane it holds."""

from __future__ import annotations

import ast
import asyncio
import socket
from pathlib import Path

import aiomqtt

from idhil.runtime.links.data_plane import DataPlane, InProcessPlane
from idhil.runtime.links.envelope import Envelope, encode, name_id
from idhil.runtime.links.mqtt_plane import MqttPlane
from idhil.runtime.links.scheduler import LoopScheduler
from idhil.runtime.links.udp_plane import UdpPlane

ROOT = Path(__file__).resolve().parents[3]


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sample() -> bytes:
    return encode(Envelope(name_id("c"), 0, name_id("P_gen"), 1, 1, 0, (1.0,)))


def test_every_plane_opens_closes_and_says_what_it_rides_on(run):
    async def scenario() -> dict[str, tuple[list[str], bool, int, int]]:
        planes: dict[str, DataPlane] = {
            "in-process": InProcessPlane(LoopScheduler(), {"P_gen": "vehicle"}).for_site(
                "vehicle"),
            "mqtt": MqttPlane("c", ["P_gen"], lambda: None),
            "udp": UdpPlane({"P_gen": udp_port()}, inbound=["P_gen"]),
        }
        out = {}
        for name, plane in planes.items():
            got: list[bytes] = []
            async with plane as p:
                p.attach(lambda payload, t, got=got: got.append(payload))
                p.send("P_gen", sample())  # to itself: each plane delivers P_gen here
                theirs = p.dispatch(aiomqtt.Topic("idhil/c/control"), b"x", 0)
                p.dispatch(aiomqtt.Topic("idhil/c/data/P_gen"), sample(), 0)
                await p.drain(0.5)
                for _ in range(50):  # a datagram takes a moment, even on loopback
                    if got:
                        break
                    await asyncio.sleep(0.01)
                p.detach()
            out[name] = (p.subscriptions(), theirs, p.refused, len(got))
        return out

    found = run(scenario())
    assert found["mqtt"][0] == ["idhil/c/data/P_gen"]
    assert found["in-process"][0] == [] and found["udp"][0] == []
    assert not any(theirs for _, theirs, _, _ in found.values())  # the control topic is not
    assert all(refused == 0 for _, _, refused, _ in found.values())
    # in-process: the sample sent; MQTT: the one dispatched (no broker: the send is counted
    # unsent); UDP: the datagram sent to its own port.
    assert {name: n for name, (_, _, _, n) in found.items()} == {
        "in-process": 1, "mqtt": 1, "udp": 1}


def test_no_module_asks_which_data_plane_it_holds():
    planes = {"UdpPlane", "MqttPlane", "InProcessPlane", "InProcessPort"}
    bad = []
    for path in (ROOT / "runtime").rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        if "Plane" not in text or "isinstance" not in text:
            continue  # parsing only the modules that could ask keeps the test fast
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "isinstance":
                kinds = node.args[1]
                names = {n.id for n in ast.walk(kinds) if isinstance(n, ast.Name)}
                names |= {n.attr for n in ast.walk(kinds) if isinstance(n, ast.Attribute)}
                if names & planes:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not bad, bad
