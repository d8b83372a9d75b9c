"""What a site gets for one real-time run: the arm command and the run package.

The arm command (JSON on the control topic) names the campaign, iteration and every site's
clock offset, and carries the coordinator's effective config as
TOML, so that sites started with the same config file follow the run parameters (window,
delays, seed) while any other difference makes a site refuse. The run package (npz on the
site's package topic) carries the arrays: the feedforward for each coupling signal the site
receives and the emulated network's delays, losses and noise for each it sends.

The start instant is not in the arm command: each site readies its device first and reports
"armed", and only then does the coordinator pick the instant and send it (`start`), so that
no site's readying can overrun it (the readiness barrier).
"""

from __future__ import annotations

import hashlib
import io
import json
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from idhil.ilc import feedforward
from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.schema import Config
from idhil.runtime.realtime import messages


@dataclass(frozen=True)
class ArmCommand:
    campaign: str
    iteration: int
    offsets_ns: dict[str, int]  # each site's clock minus the coordinator's
    config_toml: str
    packages: dict[str, str]  # site -> sha256 of its run package

    def to_json(self) -> bytes:
        return json.dumps({"cmd": "arm", **self.__dict__}).encode()

    @classmethod
    def from_message(cls, msg: dict[str, Any]) -> ArmCommand:
        """Raises MessageError naming the field that is missing or of the wrong type."""
        return cls(
            messages.field(msg, "campaign", str), messages.field(msg, "iteration", int),
            messages.offsets_map(msg),
            messages.field(msg, "config_toml", str), messages.mapping(msg, "packages", str),
        )

    def config(self) -> Config:
        return config_mod.parse(tomllib.loads(self.config_toml), "arm command")


def digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def pack(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def unpack(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def site_package(
    feedforwards: dict[str, feedforward.Feedforward],
    delays: dict[str, tuple[np.ndarray, np.ndarray]],
    noise: dict[str, np.ndarray],
) -> bytes:
    """The package for one site: ff/<signal>/... for what it receives, net/<signal>/... for
    what it sends."""
    arrays = {f"ff/{k}": v for k, v in feedforward.to_arrays(feedforwards).items()}
    for sig, (d, lost) in delays.items():
        arrays[f"net/{sig}/delay_ms"] = d
        arrays[f"net/{sig}/lost"] = lost
    for sig, nz in noise.items():
        arrays[f"net/{sig}/noise"] = nz
    return pack(arrays)


def package_feedforward(arrays: dict[str, np.ndarray]) -> dict[str, feedforward.Feedforward]:
    sub = {k[3:]: v for k, v in arrays.items() if k.startswith("ff/")}
    return feedforward.from_arrays(sub) if sub else {}
