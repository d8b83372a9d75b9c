"""Exports of one record: steps a real-time site did not run (NaN rows) stay missing in every
format, and a format the exporter does not know is refused."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest
from asammdf import MDF

from idhil.runtime.clocks import lockstep
from idhil.runtime.config import schema as config
from idhil.runtime.records.export import ExportError, Timing, run_channels, write
from idhil.runtime.records.run_record import read_archive
from idhil.runtime.sites import case_study

MISSED = slice(50, 80)  # steps 50-79: the battery site's process did not run them


@pytest.fixture(scope="module")
def realtime_style(tmp_path_factory):
    """A 2-s record in which the battery site, like a real-time site that fell behind and
    skipped, left NaN rows, and the vehicle's P_batt received instance with them."""
    cfg = config.default()
    case = case_study.build(replace(cfg, run=replace(cfg.run, window_s=(0.0, 2.0))))
    rec = lockstep.run(case.sites, case.links, case.schedules(0))
    rec.sites["battery"].outputs[MISSED] = np.nan
    for name in ("P_batt", "P_batt_des"):
        rec.coupling[name].sender[MISSED] = np.nan
    path = tmp_path_factory.mktemp("rt") / "coupling.npz"
    rec.save_npz(path)
    return run_channels(read_archive(path), rec.dt, {"campaign": "rt", "run": "iter-000"})


def test_mdf4_flags_the_steps_not_run_invalid_and_keeps_them_as_nan(realtime_style, tmp_path):
    path = write(realtime_style, tmp_path / "iter-000", "mdf")[0]
    assert path.name == "iter-000.mf4"
    t = realtime_style.t
    with MDF(path) as mdf:
        soc = mdf.get("battery.SOC")
        np.testing.assert_allclose(soc.timestamps, np.delete(t, np.r_[MISSED]), atol=1e-9)
        raw = mdf.get("battery.SOC", ignore_invalidation_bits=True)
        assert np.isnan(raw.samples[MISSED]).all() and np.isfinite(np.delete(raw.samples,
                                                                             np.r_[MISSED])).all()
        np.testing.assert_array_equal(raw.invalidation_bits[MISSED], True)
        sent = mdf.get("P_batt.sender", ignore_invalidation_bits=True)
        assert np.isnan(sent.samples[MISSED]).all()
        # A signal of a site that ran every step carries no invalidation at all.
        v = mdf.get("vehicle.v")
        assert v.samples.size == t.size and v.invalidation_bits is None


def test_parquet_holds_nulls_and_csv_empty_cells_where_steps_were_not_run(realtime_style,
                                                                          tmp_path):
    table = pq.read_table(write(realtime_style, tmp_path / "r", "parquet")[0])
    col = table.column("battery.V_cell")
    assert col.null_count == MISSED.stop - MISSED.start
    assert table.column("vehicle.v").null_count == 0
    with write(realtime_style, tmp_path / "r", "csv")[0].open(newline="") as f:
        rows = list(csv.reader(f))
    i = rows[0].index("battery.V_cell")
    cells = [r[i] for r in rows[2:]]
    assert all(c == "" for c in cells[MISSED]) and all(c != "" for c in cells[: MISSED.start])


def test_an_unknown_format_is_refused_by_name(realtime_style, tmp_path):
    with pytest.raises(ExportError, match=r"unknown export format 'xls'.*mdf, csv, parquet"):
        write(realtime_style, tmp_path / "r", "xls")
    assert not list(tmp_path.iterdir())


def test_the_absolute_axis_of_a_run_recorded_without_its_start_instant_is_refused(tmp_path):
    cfg = config.default()
    case = case_study.build(replace(cfg, run=replace(cfg.run, window_s=(0.0, 0.5))))
    rec = lockstep.run(case.sites, case.links, case.schedules(0))
    rec.save_npz(tmp_path / "coupling.npz")
    archive = read_archive(tmp_path / "coupling.npz")
    with pytest.raises(ExportError, match="iter-000 has no recorded start instant"):
        run_channels(archive, rec.dt, {"run": "iter-000"}, Timing("absolute", 0.0, None))
    run = run_channels(archive, rec.dt, {"run": "iter-000"}, Timing("cycle", 3.5, None))
    assert run.t[0] == 3.5 and "start" not in run.meta
