"""The sweep's table: one row per campaign and run, as Parquet (pandas, polars, duckdb).

Columns, in order:
    case            the case's index in the sweep
    <axis>          one column per axis (its dotted key), the case's value
                    (a list value, e.g. run.window_s, as its JSON text)
    kind            "iteration" (a run of the campaign) or "replay" (a run of its last
                    feedforward after it, nothing learned)
    iteration       the run's index (replays follow the campaign's last run)
    E, E_ratio, E_ratio_internet, floor_ratio
                    eq. 2-3 and the campaign's floor estimate (null for a replay, an
                    aborted run, or a figure the campaign did not form)
    dev_<key>       each reference deviation: RMS of the run less its zero-delay reference
                    (coupling signals [W], v_kph [kph], SOC_pct [%], fuel_g [g])
    aborted         the run was aborted (its figures are for the record only)
    wall_s          [s] the run's wall time
    worker          the Dask worker the campaign ran on
    status          "ok" or "failed" (a failed case has one row, iteration null)
    error           a failed case's one-line reason ("" otherwise)
    folder          the campaign's folder
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

FIGURES = ("E", "E_ratio", "E_ratio_internet", "floor_ratio")


def rows(cases: Sequence[dict[str, Any]], axes: Sequence[str]) -> list[dict[str, Any]]:
    """The table's rows from the cases' outcomes (task.run_case's dicts), in case order."""
    devs: list[str] = []
    for c in cases:
        for s in c.get("summaries", []) + _replay_runs(c):
            for k in s.get("reference_rms") or {}:
                if k not in devs:
                    devs.append(k)
    out = []
    for c in sorted(cases, key=lambda c: c["index"]):
        head: dict[str, Any] = {"case": c["index"]}
        head.update({a: _cell(c["case"].get(a)) for a in axes})
        tail = {"worker": c.get("worker", ""), "status": c["status"],
                "error": c.get("error", ""), "folder": c.get("folder", "")}
        runs = [("iteration", s) for s in c.get("summaries", [])]
        runs += [("replay", s) for s in _replay_runs(c)]
        if c["status"] != "ok" or not runs:
            runs = [("iteration", {})]
        for kind, s in runs:
            row = dict(head)
            row["kind"] = kind
            row["iteration"] = s.get("index")
            row.update({k: s.get(k) for k in FIGURES})
            dev = s.get("reference_rms") or {}
            row.update({f"dev_{k}": dev.get(k) for k in devs})
            row["aborted"] = s.get("aborted", False) if s else None
            row["wall_s"] = s.get("wall_s")
            row.update(tail)
            out.append(row)
    return out


def write_parquet(table: list[dict[str, Any]], path: Path) -> Path:
    """The rows as a Parquet file (written beside, then moved into place)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(table[0]) if table else ["case"]
    data = {k: [r.get(k) for r in table] for k in columns}
    arrays = {k: _array(pa, v) for k, v in data.items()}
    tmp = path.with_suffix(".tmp")
    pq.write_table(pa.table(arrays), tmp)
    tmp.replace(path)
    return path


def _array(pa: Any, values: list[Any]) -> Any:
    """A column; mixed types (an axis that is a number in one case and text in another)
    become text."""
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([None if v is None else str(v) for v in values], pa.string())


def _cell(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def _replay_runs(c: dict[str, Any]) -> list[dict[str, Any]]:
    return list((c.get("replays") or {}).get("runs", []))
