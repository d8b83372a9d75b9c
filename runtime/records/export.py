"""One run's record for test-cell tools: MDF4 (asammdf), CSV or Parquet (pyarrow).

A run is a set of channel groups on one time base `t`: one group per site, holding its
outputs, the signals derived from them and its inputs as applied, named `site.signal`; and one
group `coupling`, holding per coupling signal both instances and what shaped their difference,
named `signal.field` (sender, receiver, correction, age, delay_ms, lost: the names the sites'
MCAP files use too). Every channel carries its unit and description from the record
(`records.units`); an enumeration or flag (`vehicle.mode`, `battery.clamped`, `*.lost`) its
text per value.

The time axis (`TimeAxis`): `run` is k dt from the run's first step (s); `cycle` adds t0, the
drive-cycle time of step 0 (the window's start); `absolute` is the wall instant of each step,
from the run's recorded start instant (`meta["start"]`, said with what it is: a real-time
start or a lockstep run's wall start). Every file also carries the window, t0, the start
instant, the idhil version and the config the run used.

- MDF4 (`.mf4`): one channel group per group above, each with the master channel `t`. The
  header's start time is the start instant, less the master's first value, so that MDF's own
  absolute time (header start + t) is each step's instant on every axis (`absolute` is the
  `run` axis: MDF keeps absolute time in the header); the header's comment carries the run's
  figures, an attachment `campaign.toml` the config. A sample that is NaN in the record (a step
  a real-time site did not run) is flagged invalid (MDF4 invalidation bits); enumerations get
  value-to-text conversions.
- CSV (`.csv`): one table, `t` first; line 1 the channel names, line 2 their units, an empty
  cell where the record holds NaN (`absolute`: t in s since 1970-01-01 UTC); beside it
  `<run>.json` holds the run's figures, the value texts and the config.
- Parquet (`.parquet`): one table with the same columns; each field's metadata holds `unit`,
  `description` and `group` (and `states` for an enumeration, stored as a dictionary column
  whose index is the recorded value), the schema's metadata `idhil` the run (JSON) and
  `idhil.config` the config; null where the record holds NaN; `absolute`: t a UTC timestamp.

asammdf and pyarrow are the `idhil[export]` extra and are imported only by their writer.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from idhil.runtime.records.run_record import RunArchive, time_base
from idhil.runtime.records.units import COUPLING_FIELDS

TimeAxis = Literal["run", "cycle", "absolute"]
TIME_AXES: tuple[TimeAxis, ...] = ("run", "cycle", "absolute")
_AXIS_TEXT = {
    "run": "time since the run's first step, k dt",
    "cycle": "drive-cycle time, t0 + k dt (t0: the cycle time of step 0, the window's start)",
    "absolute": "wall instant of the step: the run's start instant + k dt",
}


class ExportError(ValueError):
    """An export that cannot be made (unknown format, a writer's library not installed)."""


@dataclass(frozen=True)
class Channel:
    name: str
    values: np.ndarray
    unit: str
    description: str
    states: Mapping[int, str] | None = None  # an enumeration's value -> text


@dataclass(frozen=True)
class Group:
    name: str
    description: str
    channels: tuple[Channel, ...]


@dataclass(frozen=True)
class Timing:
    """Where a run sits in time: `axis` chosen for `t`, `t0_s` [s] the drive-cycle time of
    step 0, `start_ns` [ns since the Unix epoch] the wall instant of step 0 (None: not
    recorded, a record from before idhil recorded it) and `start_clock` what that instant is
    (records.start)."""

    axis: TimeAxis = "run"
    t0_s: float = 0.0
    start_ns: int | None = None
    start_clock: str = ""


@dataclass(frozen=True)
class RunChannels:
    """One run as channel groups on the time base t (s; on the `absolute` axis s since the
    Unix epoch); meta says which run it is, config is the TOML the run used."""

    t: np.ndarray
    groups: tuple[Group, ...]
    meta: Mapping[str, object]
    timing: Timing = field(default_factory=Timing)
    config: str = ""
    t_ns: np.ndarray | None = None  # the absolute axis exactly: ns since the Unix epoch

    def columns(self) -> list[tuple[Group, Channel]]:
        return [(g, c) for g in self.groups for c in g.channels]

    @property
    def t_unit(self) -> str:
        return "s since 1970-01-01T00:00:00Z" if self.timing.axis == "absolute" else "s"

    @property
    def t_description(self) -> str:
        return _AXIS_TEXT[self.timing.axis]


def run_channels(archive: RunArchive, dt: float, meta: Mapping[str, object],
                 timing: Timing | None = None, config: str = "",
                 window: tuple[float, float] | None = None) -> RunChannels:
    """The channel groups of a record read back from coupling.npz, on `timing`'s axis; `dt`
    (s) gives the time base of archives written before it was recorded; `window` [s, on the
    drive cycle's time, as `campaign --window`] keeps the steps in [T0, T1) alone. ExportError
    for the `absolute` axis of a run whose start instant was not recorded, or a window that
    holds none of the run's steps."""
    timing = timing or Timing()
    groups = [_site_group(name, archive) for name, _ in sorted(archive.sites.items())]
    coupling = []
    for sig, fields in archive.coupling.items():
        for fld in COUPLING_FIELDS:
            if fld in fields:
                info = archive.unit(f"{sig}/{fld}")
                coupling.append(Channel(f"{sig}.{fld}", fields[fld], info.unit, info.description,
                                        info.states))
    groups.append(Group("coupling", "both instances of every coupling signal, indexed by k",
                        tuple(coupling)))
    n = len(groups[0].channels[0].values) if groups[0].channels else 0
    t = np.asarray(archive.t if archive.t is not None else time_base(n, dt), float)
    about = {**meta, "time_axis": timing.axis, "t0_s": timing.t0_s}
    if window is not None:
        t, groups = _cut(t, groups, timing.t0_s, window, str(meta.get("run", "?")))
        about["export_window_s"] = list(window)
    if timing.start_ns is not None:
        about["start"] = _iso(timing.start_ns)
        about["start_ns"] = timing.start_ns
        about["start_clock"] = timing.start_clock
    if timing.axis == "cycle":
        t = np.round(t + timing.t0_s, 9)
    elif timing.axis == "absolute":
        if timing.start_ns is None:
            raise ExportError(f"run {meta.get('run', '?')} has no recorded start instant "
                              "(recorded before idhil kept it): use --time run or cycle")
        t_ns = timing.start_ns + np.round(t * 1e9).astype(np.int64)
        return RunChannels(t_ns / 1e9, tuple(groups), about, timing, config, t_ns)
    return RunChannels(t, tuple(groups), about, timing, config)


def _cut(t: np.ndarray, groups: list[Group], t0: float, window: tuple[float, float],
         run: str) -> tuple[np.ndarray, list[Group]]:
    """The steps whose drive-cycle time t0 + t lies in [T0, T1), of t and of every channel."""
    cycle = t + t0
    keep = np.flatnonzero((cycle >= window[0] - 1e-9) & (cycle < window[1] - 1e-9))
    if keep.size == 0:
        have = f"{cycle[0]:g}:{cycle[-1]:g}" if cycle.size else "none"
        raise ExportError(f"--window {window[0]:g}:{window[1]:g}: no step of run {run} lies "
                          f"there (it covers {have} s of the cycle)")
    part = slice(int(keep[0]), int(keep[-1]) + 1)
    cut = [replace(g, channels=tuple(replace(c, values=c.values[part]) for c in g.channels))
           for g in groups]
    return t[part], cut


def _iso(ns: int) -> str:
    """An instant as ISO 8601 UTC, to the microsecond."""
    return datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="microseconds")


def _site_group(name: str, archive: RunArchive) -> Group:
    site = archive.sites[name]
    channels: list[Channel] = []
    seen: set[str] = set()

    def add(signal: str, values: np.ndarray, note: str = "") -> None:
        info = archive.unit(signal)
        label = f"{name}.{signal}"
        if label in seen:  # an input named like an output: keep both, apart
            label += ".input"
        seen.add(label)
        channels.append(Channel(label, values, info.unit, info.description + note, info.states))

    for i, s in enumerate(site.output_names):
        add(s, site.outputs[:, i])
    for s, values in site.derived.items():
        add(s, values, " (derived after the run)")
    for i, s in enumerate(site.input_names):
        add(s, site.inputs[:, i], " (input, as applied here)")
    return Group(name, f"the {name} site: its outputs, derived signals and inputs",
                 tuple(channels))


def check_target(out: Path) -> None:
    """ExportError unless `out` is (or can be made) a folder: it, or a folder above it,
    being a file is refused before anything is written."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise ExportError(f"--out {out}: {p} is a file, not a folder")
            return


def write(run: RunChannels, path: Path, fmt: str) -> list[Path]:
    """Write one run in `fmt` (a key of FORMATS) to `path` (its suffix is FORMATS[fmt]);
    returns the files written (the run's file first)."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format '{fmt}' (expected {', '.join(FORMATS)})")
    suffix, writer = FORMATS[fmt]
    target = path.with_suffix(suffix)
    check_target(target.parent)
    target.parent.mkdir(parents=True, exist_ok=True)
    return [target, *writer(run, target)]


def _require(module: str, fmt: str) -> None:
    try:
        __import__(module)
    except ImportError:
        raise ExportError(f"{fmt} export needs {module}: pip install 'idhil[export]'") from None


def _conversion(states: Mapping[int, str]) -> dict[str, object]:
    """asammdf's value-to-text conversion of an enumeration (its dict form)."""
    conv: dict[str, object] = {}
    for i, (value, text) in enumerate(sorted(states.items())):
        conv[f"val_{i}"] = value
        conv[f"text_{i}"] = text.encode()
    conv["default"] = b""
    return conv


def _write_mdf(run: RunChannels, path: Path) -> list[Path]:
    _require("asammdf", "MDF")
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.header.comment = _describe(run.meta)
    mdf.header.project = "idhil"
    if run.timing.start_ns is not None:
        # MDF's absolute time is the header's start plus the master channel: the start
        # instant less the master's first value makes it each step's wall instant.
        # (The master's value at step 0, not at its first sample: an export window starts
        # later, and its first sample's instant is the start plus its own k dt.)
        first = run.timing.t0_s if run.timing.axis == "cycle" else 0.0
        mdf.header.start_time = datetime.fromtimestamp(
            (run.timing.start_ns - round(first * 1e9)) / 1e9, UTC)
    t = run.t if run.t_ns is None else (run.t_ns - run.timing.start_ns) / 1e9
    master = ("t", 1)  # the master channel's name, sync type 1: time
    for g in run.groups:
        signals = []
        for c in g.channels:
            values = c.values.astype(np.uint8) if c.values.dtype == bool else c.values
            invalid = ~np.isfinite(values) if values.dtype.kind == "f" else None
            if c.states is not None and (invalid is None or not invalid.any()):
                values = values.astype(np.uint8)  # an enumeration's codes, as integers
            signals.append(Signal(
                values, t, unit=c.unit, name=c.name, comment=c.description,
                master_metadata=master,
                conversion=_conversion(c.states) if c.states is not None else None,
                invalidation_bits=invalid if invalid is not None and invalid.any() else None,
            ))
        mdf.append(signals, acq_name=g.name, comment=g.description)
    if run.config:
        mdf.attach(run.config.encode(), file_name="campaign.toml", mime="text/plain",
                   comment="the config the run used", embedded=True)
    # asammdf gives a file without the .mf4 suffix one; its return value is the file it wrote.
    written = mdf.save(path.with_name(path.stem + ".part.mf4"), overwrite=True)
    mdf.close()
    Path(written).replace(path)
    return []


_CSV_ROWS = 2048


def _text(values: np.ndarray) -> np.ndarray:
    """Each value as the shortest text that reads back to it; NaN as an empty cell."""
    if values.dtype == bool:
        return values.astype(np.uint8).astype(str)
    text = values.astype(str)
    if values.dtype.kind == "f":
        text[np.isnan(values)] = ""
    return text


def _write_csv(run: RunChannels, path: Path) -> list[Path]:
    cols = [run.t, *(c.values for _, c in run.columns())]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t", *(c.name for _, c in run.columns())])
        w.writerow([run.t_unit, *(c.unit for _, c in run.columns())])
        for k in range(0, run.t.size, _CSV_ROWS):  # in blocks: text arrays are wide
            block = np.column_stack([_text(c[k : k + _CSV_ROWS]) for c in cols])
            w.writerows(block.tolist())
    tmp.replace(path)
    side = path.with_suffix(".json")
    about = {
        "run": dict(run.meta), "config": run.config,
        "t": {"unit": run.t_unit, "description": run.t_description},
        "states": {c.name: {str(v): text for v, text in c.states.items()}
                   for _, c in run.columns() if c.states is not None},
    }
    side.write_text(json.dumps(about, indent=1), encoding="utf-8")
    return [side]


def _write_parquet(run: RunChannels, path: Path) -> list[Path]:
    _require("pyarrow", "Parquet")
    import pyarrow as pa
    import pyarrow.parquet as pq

    def meta(unit: str, text: str, group: str, states: Mapping[int, str] | None
             ) -> dict[str, str]:
        out = {"unit": unit, "description": text, "group": group}
        if states is not None:
            out["states"] = json.dumps({str(v): s for v, s in states.items()})
        return out

    if run.t_ns is not None:
        t = pa.array(run.t_ns, pa.timestamp("ns", tz="UTC"))
    else:
        t = pa.array(run.t)
    fields = [pa.field("t", t.type, metadata=meta(run.t_unit, run.t_description, "", None))]
    columns = [t]
    for g, c in run.columns():
        col = _arrow(pa, c.values, c.states)
        fields.append(pa.field(c.name, col.type,
                               metadata=meta(c.unit, c.description, g.name, c.states)))
        columns.append(col)
    schema = pa.schema(fields, metadata={"idhil": json.dumps(dict(run.meta)),
                                         "idhil.config": run.config})
    table = pa.Table.from_arrays(columns, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression="zstd")
    tmp.replace(path)
    return []


def _arrow(pa: Any, values: np.ndarray, states: Mapping[int, str] | None) -> Any:
    """One column: nulls where the record holds NaN; an enumeration as a dictionary column
    (index = the recorded value, dictionary = its text), unless it holds a value its table
    does not know (then the plain numbers, which say what was recorded)."""
    missing = np.isnan(values) if values.dtype.kind == "f" else None
    codes = np.where(missing, 0, values) if missing is not None else values
    if states is None or not np.isin(codes, list(states)).all():
        return pa.array(values, mask=missing)
    texts = [states.get(i, str(i)) for i in range(max(states) + 1)]
    indices = pa.array(codes.astype(np.int8), pa.int8(), mask=missing)
    return pa.DictionaryArray.from_arrays(indices, pa.array(texts))


def _describe(meta: Mapping[str, object]) -> str:
    return "idhil run: " + ", ".join(f"{k} {v}" for k, v in meta.items())


FORMATS: dict[str, tuple[str, Callable[[RunChannels, Path], list[Path]]]] = {
    "mdf": (".mf4", _write_mdf),
    "csv": (".csv", _write_csv),
    "parquet": (".parquet", _write_parquet),
}
