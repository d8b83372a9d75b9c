"""`idhil export`: a real lockstep campaign's runs, read back with asammdf, pyarrow and the csv
module, carry every signal with its name, unit, values and time base, enumerations with their
texts, the run's start instant, window, t0, the idhil version and its config; bad input
(including a truncated, inconsistent or missing record and `--out` naming a file) is one line
and exit status 2, with nothing written."""

from __future__ import annotations

import csv
import json
import shutil
import time
from datetime import UTC, datetime
from importlib.metadata import version

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from asammdf import MDF

from idhil.runtime import cli
from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.config import schema as config
from idhil.runtime.records.run_record import read_archive
from idhil.runtime.records.units import COUPLING_FIELDS, coupling_field, lookup

RUNS = ("iter-000", "iter-001", "reference")


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """`--window 100:110 --iterations 1`: the reference, the baseline and one learned run;
    the wall instants before and after the campaign ran."""
    cfg = config.with_overrides(config.default(), window=(WINDOW[0], WINDOW[1]))
    root = tmp_path_factory.mktemp("export") / "case-study"
    camp = Campaign.create(cfg, root)
    before = time.time_ns()
    camp.run(1)
    return root, before, time.time_ns()


WINDOW = (100.0, 110.0)


def npz_of(root, run: str):
    return root / f"{run}.npz" if run == "reference" else root / run / "coupling.npz"


def expected(root, run: str) -> dict[str, tuple[np.ndarray, str]]:
    """{channel name: (values, unit)} as the record holds them."""
    a = read_archive(npz_of(root, run))
    out = {}
    for site, rec in a.sites.items():
        for i, n in enumerate(rec.output_names):
            out[f"{site}.{n}"] = (rec.outputs[:, i], lookup(n).unit)
        for n, v in rec.derived.items():
            out[f"{site}.{n}"] = (v, lookup(n).unit)
        for i, n in enumerate(rec.input_names):
            out[f"{site}.{n}"] = (rec.inputs[:, i], lookup(n).unit)
    for sig, fields in a.coupling.items():
        for f in COUPLING_FIELDS:
            out[f"{sig}.{f}"] = (fields[f], coupling_field(sig, f).unit)
    return out


def export(root, fmt: str, *extra: str) -> int:
    return cli.main(["export", str(root), "--format", fmt, *extra])


def test_mdf4_opens_with_asammdf_and_round_trips_names_units_values_and_time(campaign, capsys):
    campaign = campaign[0]
    assert export(campaign, "mdf") == 0
    printed = capsys.readouterr().out.split()
    assert sorted(printed) == sorted(str(campaign / "export" / f"{r}.mf4") for r in RUNS)
    dt = config.load(campaign / "campaign.toml").run.dt_s
    for run in RUNS:
        want = expected(campaign, run)
        n = len(next(iter(want.values()))[0])
        with MDF(campaign / "export" / f"{run}.mf4") as mdf:
            groups = {g.channel_group.acq_name: i for i, g in enumerate(mdf.groups)}
            assert set(groups) == {"vehicle", "engine", "battery", "coupling"}
            names = {c.name for g in mdf.groups for c in g.channels} - {"t"}
            assert names == set(want)
            master = np.arange(n) * dt
            for i in groups.values():
                np.testing.assert_allclose(mdf.get_master(i), master, rtol=0, atol=1e-9)
            flagged = 0
            for name, (values, unit) in want.items():
                sig = mdf.get(name, ignore_invalidation_bits=True, raw=True)
                assert sig.unit == unit, name
                np.testing.assert_array_equal(sig.samples, values.astype(sig.samples.dtype))
                coded = values.dtype == bool or name in ("vehicle.mode", "battery.clamped")
                assert sig.samples.dtype == (np.uint8 if coded else values.dtype), name
                # NaN (a delay not measured: the sample was still in flight at the end) is
                # flagged invalid, and a plain read leaves it out.
                nan = np.isnan(values) if values.dtype.kind == "f" else np.zeros(n, bool)
                valid = mdf.get(name)
                np.testing.assert_allclose(valid.timestamps, master[~nan], rtol=0, atol=1e-9)
                flagged += int(nan.sum())
            assert flagged > 0 or run == "reference"  # no delay: nothing in flight
            assert "case-study" in mdf.header.description and run in mdf.header.description


def test_parquet_reads_back_with_pyarrow_with_units_in_the_field_metadata(campaign, capsys):
    campaign = campaign[0]
    assert export(campaign, "parquet") == 0
    for run in RUNS:
        want = expected(campaign, run)
        table = pq.read_table(campaign / "export" / f"{run}.parquet")
        assert table.column_names[0] == "t" and set(table.column_names[1:]) == set(want)
        assert table.schema.field("t").metadata[b"unit"] == b"s"
        for name, (values, unit) in want.items():
            field = table.schema.field(name)
            assert field.metadata[b"unit"].decode() == unit, name
            assert field.metadata[b"group"].decode() == name.split(".")[0] or (
                field.metadata[b"group"] == b"coupling")
            column = table.column(name)
            if pa.types.is_dictionary(column.type):  # an enumeration: index = value
                column = column.combine_chunks().indices
            np.testing.assert_array_equal(column.to_numpy(), values)
        assert b'"run": "%s"' % run.encode() in table.schema.metadata[b"idhil"]


def test_csv_has_a_name_line_a_unit_line_and_values_that_read_back_exactly(campaign, capsys):
    campaign = campaign[0]
    assert export(campaign, "csv", "--iteration", "1", "--out", str(campaign / "csv")) == 0
    assert sorted(p.name for p in (campaign / "csv").iterdir()) == ["iter-001.csv",
                                                                   "iter-001.json"]
    want = expected(campaign, "iter-001")
    with (campaign / "csv" / "iter-001.csv").open(newline="") as f:
        rows = list(csv.reader(f))
    names, units, data = rows[0], rows[1], rows[2:]
    assert names[0] == "t" and units[0] == "s" and set(names[1:]) == set(want)
    columns = dict(zip(names, zip(*data)))
    np.testing.assert_allclose(np.array(columns["t"], float), np.arange(len(data)) * 0.01,
                               rtol=0, atol=1e-9)
    for name, (values, unit) in want.items():
        assert units[names.index(name)] == unit
        text = columns[name]
        read = np.array([float(x) if x else np.nan for x in text])
        read = read.astype(values.dtype if values.dtype != bool else float)
        np.testing.assert_array_equal(read, values.astype(read.dtype), err_msg=name)


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["/nonexistent/campaign", "--format", "mdf"], "not a campaign folder"),
        (["@campaign", "--format", "xls"], "unknown export format 'xls'"),
        (["@campaign", "--format", "csv", "--iteration", "7"], "no recorded iteration 7"),
        (["@campaign", "--iteration", "0"], "the following arguments are required: --format"),
    ],
)
def test_bad_input_is_one_line_and_exit_status_2(campaign, capsys, args, problem):
    args = [str(campaign[0]) if a == "@campaign" else a for a in args]
    assert cli.main(["export", *args]) == 2
    err = capsys.readouterr().err
    assert problem in err and err.count("\n") == 1, err


def test_a_campaign_that_has_recorded_nothing_yet_says_so(tmp_path, capsys):
    Campaign.create(config.default(), tmp_path / "empty")
    assert cli.main(["export", str(tmp_path / "empty"), "--format", "csv"]) == 2
    assert "holds no recorded run yet" in capsys.readouterr().err


def start_of(root, m: int) -> int:
    return json.loads((root / f"iter-{m:03d}" / "summary.json").read_text())["start_ns"]


def test_the_cycle_axis_starts_at_the_window_and_mdf_keeps_the_start_instant(campaign, capsys):
    root, before, after = campaign
    out = root / "cycle"
    assert export(root, "mdf", "--iteration", "1", "--time", "cycle", "--out", str(out)) == 0
    start = start_of(root, 1)
    assert before <= start <= after  # the lockstep run's wall start
    with MDF(out / "iter-001.mf4") as mdf:
        t = mdf.get_master(0)
        assert t[0] == pytest.approx(WINDOW[0]) and t[-1] == pytest.approx(WINDOW[1] - 0.01)
        # MDF's absolute time, header start + master, is the run's start at step 0.
        header = mdf.header.start_time.timestamp()
        assert header + t[0] == pytest.approx(start / 1e9, abs=1e-6)
        comment = mdf.header.description
        assert "lockstep wall start" in comment and "t0_s 100.0" in comment
        assert f"idhil {version('idhil')}" in comment and "100.0, 110.0" in comment
        data, name, _ = mdf.extract_attachment(0)
        assert name.name == "campaign.toml"
        assert data.decode() == (root / "campaign.toml").read_text()


def test_enumerations_carry_their_texts_in_mdf_and_are_dictionaries_in_parquet(campaign,
                                                                                capsys):
    root = campaign[0]
    out = root / "enum"
    assert export(root, "mdf", "--iteration", "0", "--out", str(out)) == 0
    assert export(root, "parquet", "--iteration", "0", "--out", str(out)) == 0
    modes = read_archive(root / "iter-000" / "coupling.npz").sites["vehicle"]
    recorded = modes.signal("mode").astype(int)
    with MDF(out / "iter-000.mf4") as mdf:
        text = mdf.get("vehicle.mode").samples
        assert set(text.tolist()) <= {b"EV", b"HEV", b"PV"} and len(set(text.tolist())) > 1
        np.testing.assert_array_equal(text, np.array([b"EV", b"HEV", b"PV"])[recorded])
        assert set(mdf.get("battery.clamped").samples.tolist()) <= {b"within limits",
                                                                     b"clamped"}
    table = pq.read_table(out / "iter-000.parquet")
    mode = table.column("vehicle.mode")
    assert pa.types.is_dictionary(mode.type)
    assert mode.to_pandas().cat.categories.tolist() == ["EV", "HEV", "PV"]
    assert json.loads(table.schema.field("vehicle.mode").metadata[b"states"]) == {
        "0": "EV", "1": "HEV", "2": "PV"}
    assert pa.types.is_dictionary(table.column("P_batt_des.lost").type)


def test_the_absolute_axis_is_each_steps_wall_instant_in_parquet_and_csv(campaign, capsys):
    root = campaign[0]
    out = root / "absolute"
    for fmt in ("parquet", "csv"):
        assert export(root, fmt, "--iteration", "0", "--time", "absolute", "--out",
                      str(out)) == 0
    start = start_of(root, 0)
    table = pq.read_table(out / "iter-000.parquet")
    assert table.schema.field("t").type == pa.timestamp("ns", tz="UTC")
    t = table.column("t").to_numpy().astype("datetime64[ns]").astype(np.int64)
    np.testing.assert_array_equal(t, start + np.arange(t.size) * 10_000_000)
    meta = json.loads(table.schema.metadata[b"idhil"])
    assert meta["start"] == datetime.fromtimestamp(start / 1e9, UTC).isoformat(
        timespec="microseconds")
    assert meta["window_s"] == list(WINDOW) and meta["t0_s"] == WINDOW[0]
    assert meta["idhil"] == version("idhil") and meta["time_axis"] == "absolute"
    assert table.schema.metadata[b"idhil.config"].decode() == (root / "campaign.toml"
                                                               ).read_text()
    with (out / "iter-000.csv").open(newline="") as f:
        rows = list(csv.reader(f))
    assert rows[1][0] == "s since 1970-01-01T00:00:00Z"
    assert float(rows[2][0]) == pytest.approx(start / 1e9, abs=1e-6)
    side = json.loads((out / "iter-000.json").read_text())
    assert side["run"]["start_ns"] == start and side["states"]["vehicle.mode"]["2"] == "PV"
    assert side["config"] == (root / "campaign.toml").read_text()


@pytest.fixture
def copy(campaign, tmp_path):
    root = tmp_path / "case-study"
    shutil.copytree(campaign[0], root, ignore=shutil.ignore_patterns("export", "csv", "cycle",
                                                                     "enum", "absolute"))
    return root


def _truncate(root) -> str:
    path = root / "iter-000" / "coupling.npz"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return f"{path}: not a readable run record"


def _inconsistent(root) -> str:
    path = root / "iter-000" / "coupling.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["P_gen/receiver"] = arrays["P_gen/receiver"][:-5]
    np.savez(path, **arrays)
    return f"{path}: inconsistent"


def _missing(root) -> str:
    (root / "iter-000" / "coupling.npz").unlink()
    return "iter-000/coupling.npz is missing, though"


def _out_is_a_file(root) -> str:
    (root / "out").write_text("not a folder")
    return "--out"


@pytest.mark.parametrize("damage", [_truncate, _inconsistent, _missing, _out_is_a_file])
def test_a_damaged_record_or_an_out_that_is_a_file_is_one_line_and_nothing_written(
        copy, capsys, damage):
    problem = damage(copy)
    assert export(copy, "parquet", "--out", str(copy / "out")) == 2
    err = capsys.readouterr().err
    assert problem in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not (copy / "out").is_dir()



def test_an_export_window_keeps_its_steps_on_every_axis_and_their_instants(campaign, capsys):
    root = campaign[0]
    out = root / "window"
    start = start_of(root, 1)
    for fmt, axis in (("parquet", "cycle"), ("csv", "absolute"), ("mdf", "cycle")):
        assert export(root, fmt, "--iteration", "1", "--time", axis, "--window", "105:107",
                      "--out", str(out / axis)) == 0
    table = pq.read_table(out / "cycle" / "iter-001.parquet")
    t = table.column("t").to_numpy()
    assert t.size == 200 and t[0] == pytest.approx(105.0) and t[-1] == pytest.approx(106.99)
    whole = read_archive(root / "iter-001" / "coupling.npz").sites["vehicle"].signal("v")
    np.testing.assert_array_equal(table.column("vehicle.v").to_numpy(), whole[500:700])
    assert json.loads(table.schema.metadata[b"idhil"])["export_window_s"] == [105.0, 107.0]
    with (out / "absolute" / "iter-001.csv").open(newline="") as f:
        first = list(csv.reader(f))[2]
    assert float(first[0]) == pytest.approx((start + 500 * 10_000_000) / 1e9, abs=1e-6)
    with MDF(out / "cycle" / "iter-001.mf4") as mdf:
        master = mdf.get_master(0)
        header = mdf.header.start_time.timestamp()
        assert master[0] == pytest.approx(105.0)
        assert header + master[0] == pytest.approx(start / 1e9 + 5.0, abs=1e-6)
    assert export(root, "csv", "--iteration", "1", "--window", "0:10") == 2
    err = capsys.readouterr().err
    assert "--window 0:10: no step of run iter-001 lies there (it covers 100:109.99 s" in err
