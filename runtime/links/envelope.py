"""The sample envelope: one coupling sample on the wire, binary, fixed layout, checked.

Layout (little-endian), 40-byte header then the values:

    offset  size  field
    0       2     magic b"IH"
    2       1     format version (1)
    3       1     number of values n (1..16)
    4       4     campaign id (crc32 of the campaign name)
    8       4     iteration
    12      4     signal id (crc32 of the signal name)
    16      8     sequence number (unsigned; one per sample sent on a link)
    24      8     step index k (signed)
    32      8     origin timestamp, ns since the epoch (sender's wall clock)
    40      8 n   values, float64

A receiver decodes with `decode`, which raises EnvelopeError naming the first problem
(length, magic, version, value count, non-finite value); `DropCounter` keeps the tally by
reason so that nothing malformed goes unnoticed and nothing crashes a site.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import Counter
from dataclasses import dataclass

from idhil.bridges.errors import IdhilError

MAGIC = b"IH"
VERSION = 1
MAX_VALUES = 16
HEADER = struct.Struct("<2sBBIIIQqq")
HEADER_SIZE = HEADER.size  # 40


class EnvelopeError(IdhilError, ValueError):
    """A malformed envelope; `reason` is a short key for the drop counter."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Envelope:
    campaign: int
    iteration: int
    signal: int
    seq: int
    step: int
    origin_ns: int
    values: tuple[float, ...]


def name_id(name: str) -> int:
    """The 32-bit id of a campaign or signal name."""
    return zlib.crc32(name.encode())


def signal_of(data: bytes) -> int | None:
    """The signal id an encoded envelope claims (None if too short to say), read without
    decoding the rest."""
    if len(data) < HEADER_SIZE:
        return None
    return int.from_bytes(data[12:16], "little")


def encode(env: Envelope) -> bytes:
    n = len(env.values)
    if not 1 <= n <= MAX_VALUES:
        raise ValueError(f"an envelope carries 1..{MAX_VALUES} values, not {n}")
    head = HEADER.pack(
        MAGIC, VERSION, n, env.campaign, env.iteration, env.signal, env.seq, env.step,
        env.origin_ns,
    )
    return head + struct.pack(f"<{n}d", *env.values)


def decode(data: bytes) -> Envelope:
    size = len(data)
    if size < HEADER_SIZE:
        raise EnvelopeError("truncated", f"{size} bytes, a header is {HEADER_SIZE}")
    magic, version, n, campaign, iteration, signal, seq, step, origin = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise EnvelopeError("magic", f"starts with {magic!r}, not {MAGIC!r}")
    if version != VERSION:
        raise EnvelopeError("version", f"format version {version}, this is {VERSION}")
    if not 1 <= n <= MAX_VALUES:
        raise EnvelopeError("count", f"claims {n} values (1..{MAX_VALUES})")
    expected = HEADER_SIZE + 8 * n
    if size != expected:
        raise EnvelopeError("length", f"{size} bytes for {n} values (expected {expected})")
    values = struct.unpack_from(f"<{n}d", data, HEADER_SIZE)
    if not all(math.isfinite(v) for v in values):
        raise EnvelopeError("value", "NaN or infinite value")
    return Envelope(campaign, iteration, signal, seq, step, origin, values)


class DropCounter:
    """Counts dropped envelopes by reason (malformed, wrong campaign, stale iteration...)."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def drop(self, reason: str) -> None:
        self.counts[reason] += 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)
