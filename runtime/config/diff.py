"""Which keys of two configs differ, leaving out the ones a coordinator may set per run."""

from __future__ import annotations

from typing import Any

from idhil.runtime.config.schema import Config
from idhil.runtime.config.toml import to_table

# What travels in the arm command (or is each machine's own business) and may differ.
RUN_PARAMETERS = (
    "run.seed", "run.window_s", "network.", "ilc.", "campaign.", "realtime.", "sites.",
    # Where the FMU file lives on each machine: a relative path is resolved from each config
    # file's folder, so the same layout names the same FMU by other absolute paths.
    "vehicle_site.fmu",
)


def flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differing_keys(mine: Config, theirs: Config) -> list[str]:
    a, b = flatten(to_table(mine)), flatten(to_table(theirs))
    keys = sorted(set(a) | set(b))
    return [
        k for k in keys
        if not any(k == p or k.startswith(p) for p in RUN_PARAMETERS) and a.get(k) != b.get(k)
    ]
