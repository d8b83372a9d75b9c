"""One run's record for test-cell tools: MDF4 (asammdf), CSV or Parquet (pyarrow).

A run is a set of channel groups on one time base `t` (s, the step k times dt): one group per
site, holding its outputs, the signals derived from them and its inputs as applied, named
`site.signal`; and one group `coupling`, holding per coupling signal both instances and what
shaped their difference, named `signal.field` (sender, receiver, correction, age, delay_ms,
lost). Every channel carries its unit and description from the record (`records.units`).

- MDF4 (`.mf4`): one channel group per group above, each with the master channel `t`; the
  header's description says which campaign and run it is. A sample that is NaN in the record
  (a step a real-time site did not run) is also flagged invalid (MDF4 invalidation bits).
- CSV (`.csv`): one table, `t` first; line 1 the channel names, line 2 their units, an empty
  cell where the record holds NaN.
- Parquet (`.parquet`): one table with the same columns; each field's metadata holds `unit`,
  `description` and `group`, the schema's metadata `idhil` the run (JSON); null where the
  record holds NaN.

asammdf and pyarrow are the `idhil[export]` extra and are imported only by their writer.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from idhil.bridges.errors import UserError
from idhil.runtime.records.run_record import RunArchive, time_base
from idhil.runtime.records.units import COUPLING_FIELDS


class ExportError(UserError, ValueError):
    """An export that cannot be made (unknown format, a writer's library not installed)."""


@dataclass(frozen=True)
class Channel:
    name: str
    values: np.ndarray
    unit: str
    description: str


@dataclass(frozen=True)
class Group:
    name: str
    description: str
    channels: tuple[Channel, ...]


@dataclass(frozen=True)
class RunChannels:
    """One run as channel groups on the time base t (s); meta says which run it is."""

    t: np.ndarray
    groups: tuple[Group, ...]
    meta: Mapping[str, object]

    def columns(self) -> list[tuple[Group, Channel]]:
        return [(g, c) for g in self.groups for c in g.channels]


def run_channels(archive: RunArchive, dt: float, meta: Mapping[str, object]) -> RunChannels:
    """The channel groups of a record read back from coupling.npz; `dt` (s) gives the time
    base of archives written before it was recorded."""
    groups = [_site_group(name, archive) for name, _ in sorted(archive.sites.items())]
    coupling = []
    for sig, fields in archive.coupling.items():
        for fld in COUPLING_FIELDS:
            if fld in fields:
                info = archive.unit(f"{sig}/{fld}")
                coupling.append(Channel(f"{sig}.{fld}", fields[fld], info.unit, info.description))
    groups.append(Group("coupling", "both instances of every coupling signal, indexed by k",
                        tuple(coupling)))
    n = len(groups[0].channels[0].values) if groups[0].channels else 0
    t = archive.t if archive.t is not None else time_base(n, dt)
    return RunChannels(np.asarray(t, float), tuple(groups), dict(meta))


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
        channels.append(Channel(label, values, info.unit, info.description + note))

    for i, s in enumerate(site.output_names):
        add(s, site.outputs[:, i])
    for s, values in site.derived.items():
        add(s, values, " (derived after the run)")
    for i, s in enumerate(site.input_names):
        add(s, site.inputs[:, i], " (input, as applied here)")
    return Group(name, f"the {name} site: its outputs, derived signals and inputs",
                 tuple(channels))


def write(run: RunChannels, path: Path, fmt: str) -> Path:
    """Write one run in `fmt` (a key of FORMATS) to `path` (its suffix is FORMATS[fmt])."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format '{fmt}' (expected {', '.join(FORMATS)})")
    suffix, writer = FORMATS[fmt]
    target = path.with_suffix(suffix)
    target.parent.mkdir(parents=True, exist_ok=True)
    writer(run, target)
    return target


def _require(module: str, fmt: str) -> None:
    try:
        __import__(module)
    except ImportError:
        raise ExportError(f"{fmt} export needs {module}: pip install 'idhil[export]'") from None


def _write_mdf(run: RunChannels, path: Path) -> None:
    _require("asammdf", "MDF")
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.header.comment = _describe(run.meta)
    mdf.header.project = "idhil"
    master = ("t", 1)  # the master channel's name, sync type 1: time
    for g in run.groups:
        signals = []
        for c in g.channels:
            values = c.values.astype(np.uint8) if c.values.dtype == bool else c.values
            invalid = ~np.isfinite(values) if values.dtype.kind == "f" else None
            signals.append(Signal(
                values, run.t, unit=c.unit, name=c.name, comment=c.description,
                master_metadata=master,
                invalidation_bits=invalid if invalid is not None and invalid.any() else None,
            ))
        mdf.append(signals, acq_name=g.name, comment=g.description)
    # asammdf gives a file without the .mf4 suffix one; its return value is the file it wrote.
    written = mdf.save(path.with_name(path.stem + ".part.mf4"), overwrite=True)
    mdf.close()
    Path(written).replace(path)


_CSV_ROWS = 2048


def _text(values: np.ndarray) -> np.ndarray:
    """Each value as the shortest text that reads back to it; NaN as an empty cell."""
    if values.dtype == bool:
        return values.astype(np.uint8).astype(str)
    text = values.astype(str)
    if values.dtype.kind == "f":
        text[np.isnan(values)] = ""
    return text


def _write_csv(run: RunChannels, path: Path) -> None:
    cols = [run.t, *(c.values for _, c in run.columns())]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t", *(c.name for _, c in run.columns())])
        w.writerow(["s", *(c.unit for _, c in run.columns())])
        for k in range(0, run.t.size, _CSV_ROWS):  # in blocks: text arrays are wide
            block = np.column_stack([_text(c[k : k + _CSV_ROWS]) for c in cols])
            w.writerows(block.tolist())
    tmp.replace(path)


def _write_parquet(run: RunChannels, path: Path) -> None:
    _require("pyarrow", "Parquet")
    import pyarrow as pa
    import pyarrow.parquet as pq

    def field(name: str, values: np.ndarray, unit: str, text: str, group: str) -> pa.Field:
        meta = {"unit": unit, "description": text, "group": group}
        return pa.field(name, pa.from_numpy_dtype(values.dtype), metadata=meta)

    fields = [field("t", run.t, "s", "time since the run's first step, k dt", "")]
    arrays = [run.t]
    for g, c in run.columns():
        fields.append(field(c.name, c.values, c.unit, c.description, g.name))
        arrays.append(c.values)
    schema = pa.schema(fields, metadata={"idhil": json.dumps(dict(run.meta))})
    columns = [pa.array(a, mask=np.isnan(a) if a.dtype.kind == "f" else None) for a in arrays]
    table = pa.Table.from_arrays(columns, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression="zstd")
    tmp.replace(path)


def _describe(meta: Mapping[str, object]) -> str:
    return "idhil run: " + ", ".join(f"{k} {v}" for k, v in meta.items())


FORMATS: dict[str, tuple[str, Callable[[RunChannels, Path], None]]] = {
    "mdf": (".mf4", _write_mdf),
    "csv": (".csv", _write_csv),
    "parquet": (".parquet", _write_parquet),
}
