"""How a command reaches the broker, read from a config without loading the rest of it.

`idhil estop` must start fast and must work whatever else a config holds: it reads the
campaign's name and the broker-access keys of `[realtime]` (what `idhil secure init`'s
snippets set) straight from the TOML and nothing else: no plant models, no numpy. The full
schema's RealtimeConfig (config.schema) extends BrokerAccess with the other keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from idhil.runtime.config.names import DEFAULT_CAMPAIGN
from idhil.runtime.config.toml import ConfigError, from_table, read_toml


@dataclass(frozen=True)
class BrokerAccess:
    """The `[realtime]` keys that say where the broker is and who we are to it (see
    config.schema.RealtimeConfig for each key)."""

    broker: str = ""
    username: str = ""
    password_file: str = ""
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""


def read_access(path: str | Path | None) -> tuple[str, BrokerAccess]:
    """(campaign name, broker access) of a config file (None: the defaults); ConfigError for
    a file that cannot be read, is not TOML, or names a credential file that is not there."""
    if path is None:
        return DEFAULT_CAMPAIGN, BrokerAccess()
    p = Path(path)
    table = read_toml(p)
    campaign = table.get("campaign", {})
    rt = table.get("realtime", {})
    if not isinstance(campaign, dict) or not isinstance(rt, dict):
        raise ConfigError(f"{p}: [campaign] and [realtime] must be tables")
    name = campaign.get("name", DEFAULT_CAMPAIGN)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{p}: campaign.name must be a name")
    keys = {f.name for f in dataclasses.fields(BrokerAccess)}
    access = from_table(BrokerAccess, {k: v for k, v in rt.items() if k in keys}, None,
                        "realtime")
    for key in ("password_file", "ca_file", "cert_file", "key_file"):
        file = getattr(access, key)
        if file and not Path(file).is_file():
            raise ConfigError(f"realtime.{key}: no such file: {file}")
    return name, access
