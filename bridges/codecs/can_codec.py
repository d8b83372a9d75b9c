"""CAN messages from the DBC files shipped in `bridges/dbc/`, coded with cantools, with the
end-to-end checks of `bridges.codecs.e2e` (id, DLC, CRC) on every decode.

Signal values are in the units the DBC states (rpm, N m, A, V, W); conversion to SI is the
driver's business.
"""

from __future__ import annotations

import functools
import importlib.resources
from collections.abc import Mapping

import can
import cantools
from cantools.database.can import Database, Message

from idhil.bridges.codecs.e2e import frame_crc
from idhil.bridges.errors import ConfigError, FrameError, LimitError

CHECKSUM = "Checksum"
COUNTER = "Counter"


@functools.cache
def load_dbc(name: str) -> Database:
    """One of the shipped databases by name: "dyno" or "cycler"."""
    res = importlib.resources.files("idhil.bridges") / "dbc" / f"{name}.dbc"
    try:
        text = res.read_text(encoding="ascii")
    except FileNotFoundError:
        raise ConfigError(f"dbc/{name}.dbc", "no such DBC file in the bridges package") from None
    db = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(db, Database)
    return db


class MessageCodec:
    """Encode and check-and-decode one DBC message."""

    def __init__(self, dbc: str, message: str, where: str = "") -> None:
        self.where = where or f"{dbc}.dbc:{message}"
        self.message: Message = load_dbc(dbc).get_message_by_name(message)
        self.frame_id = self.message.frame_id
        self.length = self.message.length
        names = {s.name: s for s in self.message.signals}
        chk = names.get(CHECKSUM)
        if chk is None or chk.start != 56 or chk.length != 8 or self.length != 8:
            raise ConfigError(self.where, "expected an 8-byte message with Checksum in byte 7")
        if COUNTER not in names:
            raise ConfigError(self.where, "expected a Counter signal")
        self.signals = {n: (s.minimum, s.maximum) for n, s in names.items()}

    def encode(self, values: Mapping[str, float], counter: int) -> can.Message:
        """A frame carrying `values` and `counter`, checksum filled in. LimitError if a value
        lies outside its DBC range or a signal is missing (drivers clamp before they get
        here). The range check is done here, ahead of cantools' own strict mode, which
        costs several times as much per frame."""
        data = dict(values)
        data[COUNTER] = counter
        data[CHECKSUM] = 0
        if data.keys() != self.signals.keys():
            missing = sorted(set(self.signals) - set(data))
            extra = sorted(set(data) - set(self.signals))
            raise LimitError(self.where, f"signals missing {missing} or unknown {extra}")
        for name, v in data.items():
            lo, hi = self.signals[name]
            try:
                inside = (lo is None or lo <= v) and (hi is None or v <= hi)
            except TypeError:
                inside = False
            if not inside:
                raise LimitError(self.where, f"{name}={v!r} outside its DBC range [{lo}, {hi}]")
        try:
            payload = bytearray(self.message.encode(data, strict=False))
        except (cantools.database.EncodeError, KeyError, ValueError, TypeError) as exc:
            raise LimitError(self.where, f"cannot encode {dict(values)}: {exc}") from exc
        payload[7] = frame_crc(self.frame_id, payload)
        return can.Message(arbitration_id=self.frame_id, is_extended_id=False, data=payload,
                           dlc=self.length)

    def decode(self, msg: can.Message) -> dict[str, float]:
        """The signal values of `msg`; FrameError on a wrong id, DLC or checksum."""
        if msg.arbitration_id != self.frame_id or msg.is_extended_id:
            raise FrameError(self.where, f"frame id 0x{msg.arbitration_id:X} is not "
                             f"0x{self.frame_id:X}")
        if msg.is_error_frame or msg.is_remote_frame:
            raise FrameError(self.where, "error or remote frame where data was expected")
        data = bytes(msg.data)
        if msg.dlc != self.length or len(data) != self.length:
            raise FrameError(self.where, f"wrong DLC {msg.dlc} ({len(data)} data bytes), "
                             f"expected {self.length}")
        crc = frame_crc(self.frame_id, data)
        if data[7] != crc:
            raise FrameError(self.where, f"checksum 0x{data[7]:02X} does not match 0x{crc:02X}")
        try:
            decoded = self.message.decode(data, decode_choices=False, scaling=True)
        except cantools.database.DecodeError as exc:
            raise FrameError(self.where, f"does not decode: {exc}") from exc
        return {k: float(v) for k, v in decoded.items()}  # type: ignore[arg-type]

    def clamp_to_range(self, values: Mapping[str, float]) -> dict[str, float]:
        """`values` limited to the DBC ranges (for measurements, which are not set points)."""
        out: dict[str, float] = {}
        for k, v in values.items():
            lo, hi = self.signals[k]
            if lo is not None and v < lo:
                v = lo
            if hi is not None and v > hi:
                v = hi
            out[k] = v
        return out
