"""SWEEP.toml: a base config, axes over any of its keys, and the campaigns they make.

A sweep file names a base config (a file, `builtin:NAME`, or none: the built-in default),
values every campaign takes (`[set]`), a grid of axes (`[grid]`: every combination, in the
order the axes are written, the last one varying fastest) and/or an explicit list of cases
(`[[case]]`, each after the grid's). Keys are the config's dotted keys, quoted
(`"network.internet.delay"`) or as nested tables. Everything is checked before anything
runs, each case's config built as its campaign will load it: a problem is one ConfigError
naming the file, the case and the key.
"""

from __future__ import annotations

import copy
import itertools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.schema import Config
from idhil.runtime.config.toml import ConfigError, read_toml, to_table

TOP_KEYS = ("base", "name", "iterations", "replays", "out", "set", "grid", "case")


@dataclass(frozen=True)
class Case:
    """One campaign of a sweep.

    Attributes:
        index: its place in the sweep (0-based): the grid's combinations, then the cases.
        values: the axis values that make it, by dotted key (what the table's columns hold).
        cfg: its whole config, as its campaign.toml holds it.
    """

    index: int
    values: dict[str, Any]
    cfg: Config

    @property
    def folder(self) -> str:
        """Its campaign folder's name inside the sweep's folder."""
        return f"case-{self.index:03d}"

    def label(self) -> str:
        """The case in a line: its axis values (or "base" when it has none)."""
        return ", ".join(f"{k}={_show(v)}" for k, v in self.values.items()) or "base"


@dataclass(frozen=True)
class SweepSpec:
    """A parsed SWEEP.toml.

    Attributes:
        name: the sweep's name (its default folder runs/<name>). Default: the file's stem.
        base: the base config as named in the file ("" for the built-in default).
        iterations: [runs] learning iterations after run 0 of every campaign.
        replays: [runs] runs of each campaign's last feedforward after it, nothing learned
            (fresh noise, run conditions and delays): the deviations' floors. 0: none.
        out: the sweep's folder as the file names it ("" for runs/<name>).
        axes: every key that varies over the cases, in the order first written.
        cases: the campaigns, in order.
    """

    name: str
    base: str
    iterations: int
    replays: int
    out: str
    axes: tuple[str, ...]
    cases: tuple[Case, ...] = field(repr=False)

    def identity(self) -> str:
        """What makes two runs of a sweep the same sweep (resuming checks it): every case's
        values and full config, iterations and replays."""
        return json.dumps({"iterations": self.iterations, "replays": self.replays,
                           "cases": [[c.folder, _plain(c.values), config_mod.dumps(c.cfg)]
                                     for c in self.cases]}, sort_keys=True)


def load(path: str | Path) -> SweepSpec:
    """Read and check a SWEEP.toml; ConfigError (one line, naming the file) otherwise."""
    p = Path(path)
    table = read_toml(p, "sweep file")
    try:
        return parse(table, p.stem, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def parse(table: dict[str, Any], stem: str = "sweep", here: Path | None = None) -> SweepSpec:
    """A SweepSpec from a SWEEP.toml's table; `here` is the folder relative base paths are
    taken from."""
    unknown = sorted(set(table) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key (known: {', '.join(TOP_KEYS)})")
    name = _text(table, "name", stem)
    if not name or "/" in name or name.startswith("."):
        raise ConfigError(f"name: '{name}' is not a folder name")
    base = _text(table, "base", "")
    iterations = _count(table, "iterations", None)
    replays = _count(table, "replays", 0)
    if replays == 1:
        raise ConfigError("replays: 1 run shows no scatter; give 0 or at least 2")
    out = _text(table, "out", "")
    if base and not base.startswith("builtin:") and here is not None:
        base = str(here / base) if not Path(base).is_absolute() else base
    cfg = config_mod.load(base or None)
    common = flatten(_table(table, "set"), "set")
    grid = flatten(_table(table, "grid"), "grid")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid.{key}: expected a non-empty list of values, "
                              f"got {_show(values)}")
    listed = table.get("case", [])
    if not isinstance(listed, list) or not all(isinstance(c, dict) for c in listed):
        raise ConfigError("case: expected [[case]] tables")
    combos: list[dict[str, Any]] = []
    if grid or not listed:
        keys = list(grid)
        combos = [dict(zip(keys, vs)) for vs in itertools.product(*grid.values())]
    combos += [flatten(c, f"case[{i}]") for i, c in enumerate(listed)]
    base_table = to_table(cfg)
    if iterations is None:
        iterations = cfg.campaign.iterations
    cases, axes = [], []
    for i, values in enumerate(combos):
        for k in values:
            if k not in axes:
                axes.append(k)
        c = Case(i, values, _case_config({**common, **values}, base_table, i, name, iterations))
        cases.append(c)
    return SweepSpec(name, str(table.get("base", "")), iterations, replays, out, tuple(axes),
                     tuple(cases))


def with_values(base: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """A config table with dotted keys set (a copy; `base` is left as it is)."""
    out = copy.deepcopy(base)
    for key, value in values.items():
        node = out
        *parents, leaf = key.split(".")
        path = ""
        for p in parents:
            path = f"{path}.{p}" if path else p
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{key}: {path} is a value, not a section")
            node = child
        node[leaf] = value
    return out


def flatten(table: dict[str, Any], where: str) -> dict[str, Any]:
    """Nested tables as dotted keys ({"run": {"seed": 1}} -> {"run.seed": 1}); quoted dotted
    keys stay as they are."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            for k, v in flatten(value, where).items():
                out[f"{key}.{k}"] = v
        else:
            out[key] = value
    for key in out:
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"{where}: '{key}' is not a dotted config key")
    return out


def _case_config(values: dict[str, Any], base: dict[str, Any], i: int, name: str,
                 iterations: int) -> Config:
    what = ", ".join(f"{k}={_show(v)}" for k, v in values.items()) or "base"
    try:
        cfg = config_mod.parse(with_values(base, values), f"case {i} ({what})")
    except ConfigError as exc:
        raise ConfigError(str(exc) if str(exc).startswith("case ") else
                          f"case {i} ({what}): {exc}") from None
    return replace(cfg, campaign=replace(cfg.campaign, name=f"case-{i:03d}",
                                         iterations=iterations))


def _table(table: dict[str, Any], key: str) -> dict[str, Any]:
    value = table.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a table, got {_show(value)}")
    return value


def _text(table: dict[str, Any], key: str, default: str) -> str:
    value = table.get(key, default)
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a string, got {_show(value)}")
    return value


def _count(table: dict[str, Any], key: str, default: int | None) -> int | None:
    value = table.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{key}: expected a whole number >= 0, got {_show(value)}")
    return value


def _plain(values: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(values))


def _show(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v
