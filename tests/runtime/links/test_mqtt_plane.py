"""The MQTT data plane with link keys: a sample is delivered only with its own link's tag."""

from __future__ import annotations

import aiomqtt

from idhil.runtime.links.authenticity import LinkKeys, tag
from idhil.runtime.links.envelope import Envelope, encode, name_id
from idhil.runtime.links.mqtt_plane import MqttPlane

GEN_KEY = bytes(range(32))
BATT_KEY = bytes(range(2, 34))


def test_a_sample_without_its_links_tag_is_refused_and_counted():
    keys = LinkKeys({"P_gen": GEN_KEY, "P_batt": BATT_KEY})
    plane = MqttPlane("c", ["P_gen", "P_batt"], lambda: None, keys)
    got: list[bytes] = []
    plane.attach(lambda payload, t: got.append(payload))
    body = encode(Envelope(name_id("c"), 0, name_id("P_gen"), 1, 1, 0, (1.0,)))
    topic = aiomqtt.Topic("idhil/c/data/P_gen")
    for payload in (body + tag(GEN_KEY, body), body + tag(BATT_KEY, body), body):
        assert plane.dispatch(topic, payload, 0)
    assert got == [body] and plane.refused == 2
    assert not plane.dispatch(aiomqtt.Topic("idhil/c/status/x"), b"{}", 0)  # not data
