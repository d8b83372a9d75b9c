"""Who sent a coupling sample: one key per link, held by its sender and its receiver only.

A data plane alone cannot say who sent a sample (a UDP port takes any datagram; a broker
without an ACL takes any publish), and one key shared by the whole campaign proves only "a
campaign member": with the battery lab's copy, a forged engine power demand held the engine's
input 200 of 200 steps (issue 24). So each coupling signal has its own key
(`realtime.link_keys`, written by `idhil secure init` into the folders of the signal's sender
and receiver): a sample carries an HMAC-SHA256 tag (its first 16 bytes) made with its
signal's key, and a receiver takes it only if the tag checks with that key and the envelope
inside names that signal. A site that holds no key of a link can neither forge nor
read-and-alter its samples. The campaign-wide `realtime.udp_key_file` of an older `secure
init` still works, as the key of every link that has none of its own.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field
from pathlib import Path

from idhil.runtime.links.envelope import name_id, signal_of

TAG_BYTES = 16


def read_key(path: str | Path) -> bytes:
    """A key file: at least 16 bytes as hex (what `idhil secure init` writes: 32)."""
    text = Path(path).read_text(encoding="ascii").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"{path}: not a hex key") from None
    if len(key) < 16:
        raise ValueError(f"{path}: a key of {len(key)} bytes is too short (at least 16)")
    return key


def tag(key: bytes, payload: bytes) -> bytes:
    return hmac.new(key, payload, hashlib.sha256).digest()[:TAG_BYTES]


@dataclass(frozen=True)
class LinkKeys:
    keys: dict[str, bytes] = field(default_factory=dict)  # signal -> its link's key
    fallback: bytes | None = None  # the one campaign key of an older `secure init`

    @classmethod
    def from_files(cls, link_keys: dict[str, str], campaign_key: str = "") -> LinkKeys:
        return cls({sig: read_key(path) for sig, path in link_keys.items()},
                   read_key(campaign_key) if campaign_key else None)

    @property
    def active(self) -> bool:
        """True when samples are tagged and checked (some key is held)."""
        return bool(self.keys) or self.fallback is not None

    def key_for(self, signal: str) -> bytes | None:
        return self.keys.get(signal, self.fallback)

    def seal(self, signal: str, payload: bytes) -> bytes:
        """The payload with its tag, when keys are active (else as it is)."""
        if not self.active:
            return payload
        key = self.key_for(signal)
        if key is None:
            raise KeyError(f"no key for link {signal}: realtime.link_keys lacks it")
        return payload + tag(key, payload)

    def open(self, signal: str, data: bytes) -> bytes | None:
        """The envelope of a sample that arrived for `signal`, or None when it is not that
        link's sender's: no key of that link here, a tag that does not check, or an envelope
        naming another signal. Without keys, data is taken as it is."""
        if not self.active:
            return data
        key = self.key_for(signal)
        body, got = data[:-TAG_BYTES], data[-TAG_BYTES:]
        if key is None or len(data) <= TAG_BYTES or not hmac.compare_digest(got, tag(key, body)):
            return None
        if signal_of(body) != name_id(signal):
            return None
        return body
