"""Units: every signal the case study records has one, and coupling.npz carries its time base
and unit table (while archives written before them still load)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from idhil.runtime.clocks import lockstep
from idhil.runtime.config import schema as config
from idhil.runtime.records import npz
from idhil.runtime.records.mcap import signals_channel
from idhil.runtime.records.run_record import load_npz, read_archive
from idhil.runtime.records.units import COUPLING_FIELDS, SIGNALS, coupling_field, lookup
from idhil.runtime.sites import case_study


@pytest.fixture(scope="module")
def short_cfg():
    cfg = config.default()
    return replace(cfg, run=replace(cfg.run, window_s=(0.0, 2.0)))


@pytest.fixture(scope="module")
def record(short_cfg):
    case = case_study.build(short_cfg)
    return lockstep.run(case.sites, case.links, case.schedules(0), seed=short_cfg.run.seed)


def _rig_signal_names(cfg) -> set[str]:
    """What the rig sites record besides the model sites' signals (no device is opened)."""
    rigs = replace(cfg, sites=replace(cfg.sites,
                                      engine=replace(cfg.sites.engine, dyno_ak="tcp://127.0.0.1:1"),
                                      battery=replace(cfg.sites.battery, cycler="tcp://127.0.0.1:1")))
    case = case_study.build(rigs, rigs=True)
    names: set[str] = set()
    for site in case.sites:
        outputs = {n: np.zeros(3) for n in site.output_names}
        names |= set(site.input_names) | set(site.output_names) | set(site.derive(outputs))
    return names


def test_every_signal_the_case_study_records_has_a_unit_and_a_meaning(record, short_cfg):
    names = {n for s in record.sites.values() for n in s.names()} | _rig_signal_names(short_cfg)
    missing = sorted(n for n in names if lookup(n) is None)
    assert not missing, f"no unit in records/units.py for {missing}"
    for n in names:
        info = lookup(n)
        assert info.unit and info.description, n
    assert lookup("v").unit == "m/s" and lookup("T_engine").unit == "N m"
    assert lookup("fuel_rate").unit == "kg/s" and lookup("V_rc0").unit == "V"
    assert lookup("no_such_signal") is None


def test_coupling_fields_take_the_signals_unit_where_they_are_its_value():
    assert coupling_field("P_batt", "sender").unit == "W"
    assert coupling_field("P_batt", "correction").unit == "W"
    assert coupling_field("P_batt", "delay_ms").unit == "ms"
    assert coupling_field("P_batt", "age").unit == "steps"


def test_coupling_npz_records_the_time_base_and_every_unit(record, tmp_path):
    path = tmp_path / "coupling.npz"
    record.save_npz(path)
    archive = read_archive(path)
    assert archive.t is not None and archive.t.shape == (record.steps,)
    np.testing.assert_allclose(archive.t, np.arange(record.steps) * record.dt)
    assert archive.units["t"].unit == "s"
    for site in record.sites.values():
        for n in site.names():
            assert n in archive.units and archive.unit(n) == lookup(n)
    for sig in record.coupling:
        for fld in COUPLING_FIELDS:
            assert archive.unit(f"{sig}/{fld}") == coupling_field(sig, fld)
    # The time base and the unit table are not mistaken for coupling signals.
    assert set(archive.coupling) == set(record.coupling)
    coupling, sites = load_npz(path)
    assert set(coupling) == set(record.coupling) and set(sites) == set(record.sites)


def test_an_archive_written_before_time_and_units_were_recorded_still_loads(record, tmp_path):
    path = tmp_path / "coupling.npz"
    record.save_npz(path)
    with np.load(path) as z:
        old = {k: z[k] for k in z.files if k not in ("t", "units")}
    npz.save(path, old)
    archive = read_archive(path)
    assert archive.t is None and archive.units == {}
    assert archive.unit("P_batt/sender").unit == "W"  # from the table instead
    assert archive.unit("SOC") == lookup("SOC")
    np.testing.assert_array_equal(archive.coupling["P_batt"]["sender"],
                                  record.coupling["P_batt"].sender)


def test_the_sites_mcap_schema_describes_each_signal_with_its_unit():
    schema = signals_channel("battery", ("P_batt", "I_cell", "V_rc0")).schema
    props = schema["properties"]["values"]["properties"]
    assert props["I_cell"]["description"].endswith("[A]")
    assert props["V_rc0"]["description"].endswith("[V]")
    json.dumps(schema)  # still plain JSON Schema


def test_enumerations_and_flags_carry_a_text_per_value_and_continuous_signals_none():
    assert lookup("mode").states == {0: "EV", 1: "HEV", 2: "PV"}
    assert lookup("clamped").states == {0: "within limits", 1: "clamped"}
    assert coupling_field("P_batt", "lost").states == {0: "arrived", 1: "lost"}
    assert lookup("P_batt").states is None and coupling_field("P_batt", "sender").states is None



def test_every_torque_is_spelled_n_m_in_the_unit_table():
    units = {info.unit for info in SIGNALS.values()}
    assert "N m" in units and not units & {"Nm", "N.m", "N*m", "N·m"}
