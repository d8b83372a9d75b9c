"""Control-plane messages are checked against their schemas: anything else is one refusal
with a reason, never an exception of another kind."""

from __future__ import annotations

import contextlib
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from idhil.runtime.realtime import messages
from idhil.runtime.realtime.run_plan import ArmCommand


@pytest.mark.parametrize(("payload", "reason"), [
    (b"[1]", "shape"),                       # the JSON array of issue 10
    (b"1", "shape"),
    (b"null", "shape"),
    (b"{not json", "json"),
    (b"\xff\xfe", "json"),
    (b"{}", "field"),
    (b'{"cmd": 3}', "field"),
    (b'{"cmd": "format-disk"}', "cmd"),
    (b"{" + b'"x": 1,' * 700_000 + b'"cmd": "abort"}', "size"),
])
def test_a_malformed_control_message_is_refused_with_a_reason(payload, reason):
    with pytest.raises(messages.MessageError) as err:
        messages.control(payload)
    assert err.value.reason == reason


@pytest.mark.parametrize(("obj", "fn"), [
    ({"cmd": "ping", "id": "x", "t1": 1}, messages.ping),
    ({"cmd": "ping", "id": 1, "t1": True}, messages.ping),
    ({"cmd": "ping", "id": 1, "t1": 2, "site": 7}, messages.ping),
    ({"cmd": "abort", "iteration": "3"}, messages.abort),
    ({"cmd": "offsets", "iteration": 0, "offsets_ns": {"engine": 1.5}}, messages.offsets),
    ({"cmd": "offsets", "offsets_ns": {}}, messages.offsets),
    ({"cmd": "offsets", "iteration": 0, "offsets_ns": {"engine": 10**30}}, messages.offsets),
    ({"cmd": "offsets", "iteration": 0, "offsets_ns": {"engine": -601 * 10**9}},
     messages.offsets),
    ({"cmd": "arm", "campaign": "c", "iteration": 0, "offsets_ns": {"vehicle": 10**30},
      "config_toml": "", "packages": {}}, ArmCommand.from_message),
    ({"cmd": "start", "iteration": 0, "start_at_ns": 0}, messages.start),
    ({"cmd": "start", "iteration": 0}, messages.start),
    ({"cmd": "arm", "campaign": "c", "iteration": 0, "start_at_ns": 1,
      "offsets_ns": {"vehicle": "0"}, "config_toml": "", "packages": {}},
     ArmCommand.from_message),
    ({"cmd": "arm", "campaign": "c", "iteration": 0, "start_at_ns": 1,
      "offsets_ns": [], "config_toml": "", "packages": {}}, ArmCommand.from_message),
])
def test_a_field_of_the_wrong_type_is_refused(obj, fn):
    with pytest.raises(messages.MessageError):
        fn(obj)


def test_well_formed_messages_parse():
    assert messages.control(b'{"cmd": "abort", "iteration": 2}') == (
        "abort", {"cmd": "abort", "iteration": 2})
    assert messages.abort({"iteration": 2}).reason == "abort command"
    assert messages.estop(b'{"by": "operator@x", "reason": "smoke"}', "operator") == (
        messages.Estop("operator", "operator@x", "smoke", 0))
    assert messages.clear(b'{"by": "operator@x", "press": "p1"}') == messages.Clear(
        "operator@x", "p1")
    assert messages.estop(b'{"by": "b", "t_ns": 5, "id": "p1"}', "estop").press == "p1"
    assert messages.estop(b'{"by": "b", "t_ns": 5}', "estop").press == "estop:5"
    lease = {"session": "s1", "host": "h", "pid": 7, "since_ns": 1, "renewed_ns": 2}
    assert messages.lease(json.dumps(lease)) == messages.Lease("s1", "h", 7, 1, 2)
    assert messages.lease(b"") is None
    assert messages.status(b"") == {"state": "gone"}
    assert messages.pong(json.dumps({"id": 1, "t1": 2, "t2": 3, "t3": 4})) == messages.Pong(
        1, 2, 3, 4)


@pytest.mark.parametrize("payload", [b"[1]", b'{"by": 1}', b'{"reason": "x"}', b"{}", b"x"])
def test_a_malformed_estop_is_refused(payload):
    with pytest.raises(messages.MessageError):
        messages.estop(payload, "battery")


@pytest.mark.parametrize("payload", [b'{"by": "intruder"}', b'{"by": "x", "press": 3}', b""])
def test_a_clear_that_names_no_press_is_refused(payload):
    with pytest.raises(messages.MessageError):
        messages.clear(payload)


def test_of_two_claims_made_at_once_the_earlier_holds():
    a, b = messages.Lease("a", "h", 1, 10, 10), messages.Lease("b", "h", 2, 11, 11)
    assert a.wins_over(b) and not b.wins_over(a)
    assert messages.Lease("a", "h", 1, 10, 10).wins_over(messages.Lease("b", "h", 1, 10, 10))


PROGRESS = {"site": "battery", "iteration": 2, "k": 611, "steps": 1200, "late_steps": 1,
            "missed": 0, "links": {"P_batt_des": {"received": 600, "lost": 5}}}


def test_a_progress_message_parses():
    assert messages.progress(json.dumps(PROGRESS)) == messages.Progress(
        "battery", 2, 611, 1200, 1, 0, {"P_batt_des": messages.LinkProgress(600, 5)})


@pytest.mark.parametrize("change", [
    {"k": "611"}, {"steps": None}, {"late_steps": -1}, {"k": -2}, {"missed": 1.5},
    {"links": []}, {"links": {"P_batt_des": 3}}, {"links": {"P_batt_des": {"received": 1}}},
    {"links": {"P_batt_des": {"received": 1, "lost": -4}}}, {"site": 7},
])
def test_a_malformed_progress_message_is_refused(change):
    with pytest.raises(messages.MessageError):
        messages.progress(json.dumps({**PROGRESS, **change}))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=200),
                 st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=8),
                              lambda c: st.lists(c, max_size=4) | st.dictionaries(
                                  st.sampled_from(["cmd", "id", "t1", "site", "iteration",
                                                   "by", "reason", "state", "k", "steps",
                                                   "links", "press", "session", "pid",
                                                   "since_ns", "renewed_ns"]), c,
                                  max_size=5),
                              max_leaves=10).map(lambda o: json.dumps(o).encode())))
def test_nothing_a_peer_sends_raises_anything_but_a_message_error(payload):
    for parse in (messages.control, lambda p: messages.estop(p, "x"), messages.clear,
                  messages.status, messages.pong, messages.progress, messages.lease):
        with contextlib.suppress(messages.MessageError):
            out = parse(payload)
            if parse is messages.control:
                cmd, obj = out
                fn = {"ping": messages.ping, "abort": messages.abort,
                      "arm": ArmCommand.from_message}.get(cmd)
                if fn is not None:
                    fn(obj)


def test_an_offset_beyond_its_physical_bounds_is_refused_with_its_own_reason():
    with pytest.raises(messages.MessageError) as far:
        messages.offsets({"iteration": 1, "offsets_ns": {"battery": 10**30}})
    assert far.value.reason == "offset_range"
    held = {"battery": -250_000_000, "engine": 180_000_000}
    messages.offsets_change(held, {"battery": -249_000_000, "vehicle": 5})  # drift: taken
    with pytest.raises(messages.MessageError) as jump:
        messages.offsets_change(held, {"engine": 180_000_000 + 101_000_000})
    assert jump.value.reason == "offset_jump" and "101 ms" in str(jump.value)


def test_the_start_command_parses_once_every_site_is_armed():
    cmd, obj = messages.control(b'{"cmd": "start", "iteration": 3, "start_at_ns": 17}')
    assert cmd == "start" and messages.start(obj) == messages.Start(3, 17)
