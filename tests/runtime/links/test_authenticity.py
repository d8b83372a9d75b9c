"""One key per link: a sample is taken only with its own link's tag and naming its signal."""

from __future__ import annotations

from idhil.runtime.links.authenticity import LinkKeys, tag
from idhil.runtime.links.envelope import Envelope, encode, name_id

ENGINE_DEMAND = bytes(range(32))  # P_eng_dmd's key: the vehicle's and the engine's
BATTERY_LINK = bytes(range(1, 33))  # P_batt_des's key: the vehicle's and the battery's


def sample(signal: str, value: float) -> bytes:
    return encode(Envelope(name_id("c"), 0, name_id(signal), 1, 1, 0, (value,)))


def test_a_sample_with_its_links_tag_is_taken():
    engine = LinkKeys({"P_eng_dmd": ENGINE_DEMAND})
    vehicle = LinkKeys({"P_eng_dmd": ENGINE_DEMAND, "P_batt_des": BATTERY_LINK})
    body = sample("P_eng_dmd", 40e3)
    assert engine.open("P_eng_dmd", vehicle.seal("P_eng_dmd", body)) == body


def test_another_links_key_forges_nothing():
    # Issue 24: with the battery lab's key a forged 150 kW P_eng_dmd held the engine's input.
    engine = LinkKeys({"P_eng_dmd": ENGINE_DEMAND})
    battery = LinkKeys({"P_batt_des": BATTERY_LINK})
    forged = sample("P_eng_dmd", 150e3)
    assert engine.open("P_eng_dmd", forged + tag(BATTERY_LINK, forged)) is None
    assert engine.open("P_eng_dmd", forged) is None  # no tag at all
    # A genuine P_batt_des sample, tag and all, replayed on the engine's link: refused too.
    assert engine.open("P_eng_dmd", battery.seal("P_batt_des", sample("P_batt_des", 1.0))) is None


def test_a_tag_made_with_the_right_key_for_another_signal_is_refused():
    vehicle = LinkKeys({"P_eng_dmd": ENGINE_DEMAND, "P_batt_des": BATTERY_LINK})
    other = sample("P_batt_des", 1.0)
    assert vehicle.open("P_eng_dmd", other + tag(ENGINE_DEMAND, other)) is None


def test_the_one_campaign_key_of_an_older_secure_init_still_serves_every_link():
    old = LinkKeys(fallback=ENGINE_DEMAND)
    body = sample("P_gen", 1.0)
    assert old.open("P_gen", old.seal("P_gen", body)) == body
    assert LinkKeys().open("P_gen", body) == body  # no keys: taken as it is (loopback only)
