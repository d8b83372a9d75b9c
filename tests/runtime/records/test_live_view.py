"""The live view: a Foxglove WebSocket server (foxglove-sdk) fed by the MCAP recorder, read
by a real WebSocket client speaking Foxglove's protocol."""

from __future__ import annotations

import asyncio
import json
import socket

import pytest
import websockets
from mcap.reader import make_reader

from idhil.runtime.config.toml import ConfigError
from idhil.runtime.records.live_view import (
    REFUSED_SUBPROTOCOL,
    SUBPROTOCOL,
    LiveView,
    how_to_open,
)
from idhil.runtime.records.mcap import (
    McapRecorder,
    clock_channel,
    coupling_received_channel,
    events_channel,
    signals_channel,
)
from tests.runtime.records.foxglove_client import FoxgloveClient


def test_the_live_view_streams_what_the_recorder_writes_on_the_same_topics_and_schemas(
        tmp_path, run):
    path = tmp_path / "battery.mcap"

    async def scenario() -> FoxgloveClient:
        with LiveView("127.0.0.1", 0, "idhil battery") as view:
            async with FoxgloveClient(view.url) as fox:
                rec = McapRecorder(path, events=events_channel("battery"), source="battery",
                                   live=view)
                ids = [rec.add_channel(ch) for ch in (
                    coupling_received_channel("battery", "P_batt_des"),
                    signals_channel("battery", ("SOC",)), clock_channel("battery"))]
                await fox.until(lambda: len(fox.topics()) == 4, 5.0, "the channels")
                steps = iter(range(10_000))

                def probe() -> None:
                    k = next(steps)
                    rec.write(ids[1], 1_000 + k, {"k": k, "t": k / 100, "values": {"SOC": 0.5}})

                await fox.until_streaming(probe, 5.0)
                fox.received.clear()
                rec.write(ids[0], 2_000, {"k": 7, "t": 0.07, "held": float("nan"),
                                          "correction": 0.0, "receiver": 3.0, "age": 2,
                                          "stale": False})
                rec.write(ids[2], 2_001, {"k": 7, "t": 0.07, "lateness_us": 12.5,
                                          "late_steps": 0, "missed": 0}, live=False)
                rec.event(2_002, "trip", "cell voltage below 2.0 V")
                await fox.until(lambda: len(fox.received) >= 2, 5.0, "the messages")
                rec.close()
                await fox.until(lambda: not fox.channels, 5.0, "the channels withdrawn")
        return fox

    fox = run(scenario())
    assert fox.server_info["name"] == "idhil battery"
    with path.open("rb") as f:
        reader = make_reader(f)
        schemas = {ch.topic: reader.get_summary().schemas[ch.schema_id]
                   for ch in reader.get_summary().channels.values()}
        written = {(ch.topic, m.log_time): m.data for _, ch, m in reader.iter_messages()}
    # the same channel list, the same schema names and bytes
    assert set(fox.ever_advertised) == set(schemas)
    for topic, ch in fox.ever_advertised.items():
        assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema")
        assert ch["schemaName"] == schemas[topic].name
        assert json.loads(ch["schema"]) == json.loads(schemas[topic].data)
    # the same bytes, the decimated message kept out of the stream only
    assert [(t, ns) for t, ns, _ in fox.received] == [
        ("/battery/coupling/P_batt_des/received", 2_000), ("/battery/events", 2_002)]
    for topic, ns, data in fox.received:
        assert data == written[(topic, ns)]
    assert ("/battery/clock", 2_001) in written
    assert sorted(fox.unadvertised) == sorted(schemas)


def test_a_live_view_whose_port_is_taken_is_one_clear_error():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ConfigError, match=f"live view on 127.0.0.1:{port}: .*in use"):
            LiveView("127.0.0.1", port, "idhil vehicle")


def test_each_subprotocol_a_client_may_offer_gets_what_the_docs_say(run):
    """A WebSocket client (the `websockets` package) offering each subprotocol: the SDK's
    name is accepted with serverInfo, the older name alone is refused with HTTP 400, both
    together get the SDK's, none is refused too."""

    async def attempt(url: str, offered: list[str]) -> tuple[int, str, str]:
        try:
            async with websockets.connect(url, subprotocols=offered or None,
                                          open_timeout=5) as ws:
                first = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
                return 101, ws.subprotocol or "", first["op"]
        except websockets.InvalidStatus as exc:
            return exc.response.status_code, "", ""

    async def scenario() -> dict[str, tuple[int, str, str]]:
        with LiveView("127.0.0.1", 0, "idhil engine") as view:
            return {" ".join(o) or "(none)": await attempt(view.url, o) for o in (
                [SUBPROTOCOL], [REFUSED_SUBPROTOCOL], [REFUSED_SUBPROTOCOL, SUBPROTOCOL], [])}

    got = run(scenario())
    assert got == {
        "foxglove.sdk.v1": (101, "foxglove.sdk.v1", "serverInfo"),
        "foxglove.websocket.v1": (400, "", ""),
        "foxglove.websocket.v1 foxglove.sdk.v1": (101, "foxglove.sdk.v1", "serverInfo"),
        "(none)": (400, "", ""),
    }
    assert SUBPROTOCOL in how_to_open("ws://h:1") and REFUSED_SUBPROTOCOL in how_to_open("x")
