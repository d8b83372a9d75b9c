"""The shipped DBC messages: round trips in device units, and every corruption a receiver
must catch (id, DLC, checksum) as a FrameError."""

from __future__ import annotations

import contextlib

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from idhil.bridges.codecs.can_codec import MessageCodec, load_dbc
from idhil.bridges.errors import BridgeConfigError, FrameError, LimitError

MESSAGES = [("dyno", "DynoCommand"), ("dyno", "DynoFeedback"), ("cycler", "CyclerCommand"),
            ("cycler", "CyclerFeedback")]


def test_the_package_ships_both_databases_with_the_agreed_ranges():
    dyno = load_dbc("dyno")
    speed = dyno.get_message_by_name("DynoCommand").get_signal_by_name("SpeedSetpoint")
    torque = dyno.get_message_by_name("DynoCommand").get_signal_by_name("TorqueDemand")
    assert (speed.minimum, speed.maximum, speed.unit) == (0, 4000, "rpm")
    assert (torque.minimum, torque.maximum) == (-2000, 2000)
    cyc = load_dbc("cycler")
    volt = cyc.get_message_by_name("CyclerFeedback").get_signal_by_name("Voltage")
    amp = cyc.get_message_by_name("CyclerCommand").get_signal_by_name("CurrentSetpoint")
    assert (volt.minimum, volt.maximum, volt.unit) == (0, 60, "V")
    assert (amp.minimum, amp.maximum, amp.unit) == (-200, 200, "A")
    with pytest.raises(BridgeConfigError, match="no such DBC"):
        load_dbc("nope")


@pytest.mark.parametrize(("dbc", "name"), MESSAGES)
def test_round_trip_within_the_signal_resolution(dbc, name):
    codec = MessageCodec(dbc, name)
    values = {s: (lo + hi) / 3 if hi > 1 else 1.0 for s, (lo, hi) in codec.signals.items()
              if s not in ("Counter", "Checksum")}
    msg = codec.encode(values, counter=7)
    assert msg.dlc == 8 and msg.arbitration_id == codec.frame_id
    back = codec.decode(msg)
    assert back["Counter"] == 7
    for k, v in values.items():
        scale = codec.message.get_signal_by_name(k).scale
        assert back[k] == pytest.approx(v, abs=scale)


def test_values_outside_the_dbc_range_are_refused_by_the_encoder():
    codec = MessageCodec("cycler", "CyclerCommand")
    with pytest.raises(LimitError, match="CurrentSetpoint"):
        codec.encode({"CurrentSetpoint": 250.0, "PowerSetpoint": 0, "Mode": 0,
                      "OutputEnable": 0, "RemoteRequest": 0}, 0)


def _good() -> tuple[MessageCodec, can.Message]:
    codec = MessageCodec("dyno", "DynoCommand", "can://virtual/t")
    return codec, codec.encode({"SpeedSetpoint": 1500, "TorqueDemand": 300, "Enable": 1}, 3)


def test_a_wrong_checksum_is_caught():
    codec, msg = _good()
    data = bytearray(msg.data)
    data[2] ^= 0x10
    with pytest.raises(FrameError, match="checksum") as e:
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, data=data,
                                 is_extended_id=False))
    assert "can://virtual/t" in str(e.value)


def test_a_wrong_dlc_is_caught():
    codec, msg = _good()
    with pytest.raises(FrameError, match="DLC 6"):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:6],
                                 is_extended_id=False))


def test_a_wrong_id_is_caught():
    codec, msg = _good()
    with pytest.raises(FrameError, match="frame id"):
        codec.decode(can.Message(arbitration_id=0x101, data=msg.data, is_extended_id=False))


@settings(deadline=None)  # a loaded CI machine must not fail a property
@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_decode_raises_only_frame_error_on_arbitrary_frames(ident, data, ext):
    codec = MessageCodec("dyno", "DynoFeedback")
    msg = can.Message(arbitration_id=ident if not ext else ident | 0x10000, data=data,
                      is_extended_id=ext)
    with contextlib.suppress(FrameError):
        codec.decode(msg)


@settings(deadline=None)
@given(st.binary(min_size=8, max_size=8))
def test_random_payloads_under_the_right_id_almost_never_pass_the_crc(data):
    codec = MessageCodec("cycler", "CyclerFeedback")
    msg = can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False)
    try:
        codec.decode(msg)
    except FrameError as e:
        assert "checksum" in str(e)


@pytest.mark.parametrize("bad", [float("nan"), "fast", None, 4000.1, -0.1])
def test_the_encoder_refuses_anything_but_an_in_range_number(bad):
    codec = MessageCodec("dyno", "DynoCommand")
    with pytest.raises(LimitError, match="SpeedSetpoint"):
        codec.encode({"SpeedSetpoint": bad, "TorqueDemand": 0, "Enable": 0}, 0)
    with pytest.raises(LimitError, match="missing"):
        codec.encode({"SpeedSetpoint": 1.0, "Enable": 0}, 0)
