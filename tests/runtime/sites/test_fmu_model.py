"""What an FMU must be for a site to drive it: each problem is one line naming it, found when
the config is built (so `idhil check` and every site refuse it before any step)."""

import zipfile

import pytest

from idhil.runtime.config import schema as config
from idhil.runtime.config.toml import ConfigError
from idhil.runtime.sites import case_study
from idhil.runtime.sites.fmu_model import FmuError


def build(fmu, **vehicle_site):
    return case_study.build(config.parse({
        "run": {"window_s": [0.0, 5.0]}, "vehicle_site": {"fmu": str(fmu), **vehicle_site}}))


def refusal(fmu, **vehicle_site) -> str:
    with pytest.raises(FmuError) as err:
        build(fmu, **vehicle_site)
    line = str(err.value)
    assert "\n" not in line and line.startswith("vehicle_site.fmu")
    return line


def test_a_file_that_is_not_an_fmu_is_refused(tmp_path):
    text = tmp_path / "notes.fmu"
    text.write_text("not a zip archive")
    assert "notes.fmu is not an FMU (not a zip archive)" in refusal(text)
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("readme.txt", "no model description here")
    assert "empty.fmu is not an FMU" in refusal(empty)
    assert "does not exist" in refusal(tmp_path / "missing.fmu")


def test_a_model_exchange_fmu_is_refused_as_the_wrong_kind(fmus):
    line = refusal(fmus["decay_me3"])
    assert "offers model exchange only" in line and "co-simulation" in line


def test_a_missing_variable_is_named_with_the_key_that_maps_it(fmus):
    line = refusal(fmus["nobrake2"])
    assert "has no variable 'F_brake' (for F_brake)" in line
    assert "vehicle_site.fmu_variables.F_brake" in line
    line = refusal(fmus["vehicle2"], fmu_variables={"P_gen": "Pgen"})
    assert "has no variable 'Pgen' (for P_gen)" in line


def test_a_variable_of_the_wrong_causality_is_refused(fmus):
    assert "variable 'v' (for P_gen) is output, not input" in refusal(
        fmus["vehicle2"], fmu_variables={"P_gen": "v"})


def test_a_unit_no_factor_converts_is_refused(fmus):
    assert "variable 'v' (for v) is in 'ft/s', which idhil cannot convert to m/s" in refusal(
        fmus["feet2"])


def test_every_unit_that_cannot_be_converted_is_named_in_the_one_refusal(fmus):
    line = refusal(fmus["badunits2"])
    assert "variable 'P_batt' (for P_batt) is in 'A' (A^1), not a quantity of W" in line
    assert "variable 'SOC' (for SOC) is in 'K' (K^1), not a quantity of 1" in line
    assert "variable 'v' (for v) is in 'ft/s', which idhil cannot convert to m/s" in line
    assert line.count("; ") == 2


def test_units_the_fmu_defines_by_factor_or_names_are_converted(fmus):
    vehicle = build(fmus["scaled2"]).site("vehicle")
    ports = {p.signal: p for p in (*vehicle.iface.inputs, *vehicle.iface.outputs)}
    assert ports["P_gen"].factor == 1000.0 and ports["P_batt_des"].factor == 1000.0
    assert ports["SOC"].factor == 0.01 and ports["v_ref"].factor == pytest.approx(1 / 3.6)
    assert ports["v"].factor == pytest.approx(1 / 3.6)  # "kph", named only
    assert not ports["u_driver"].scaled and ports["P_gen"].offset == 0.0


def test_declared_si_units_pass_in_fmi_2_and_3(fmus):
    for variant in ("vehicle2", "vehicle3"):
        vehicle = build(fmus[variant]).site("vehicle")
        # all but the forecast, which an FMU provides only when it is mapped
        assert {p.signal for p in vehicle.iface.outputs} == set(vehicle.output_names) - {
            "P_batt_des_forecast"}


def test_the_variable_map_takes_only_vehicle_signals_and_keeps_the_coupled_ones(fmus):
    assert "fmu_variables.P_foo: not a vehicle signal" in refusal(
        fmus["vehicle2"], fmu_variables={"P_foo": "x"})
    assert "fmu_variables.SOC: the FMU must provide SOC" in refusal(
        fmus["vehicle2"], fmu_variables={"SOC": ""})


def test_an_fmu_that_cannot_restore_its_state_needs_no_feedthrough_declared(fmus):
    line = refusal(fmus["stateless2"])
    assert "canGetAndSetFMUstate" in line and "fmu_direct_feedthrough = false" in line
    build(fmus["stateless2"], fmu_direct_feedthrough=False)  # accepted so


def test_the_fmu_keys_are_in_the_default_config_and_type_checked():
    vs = config.default().vehicle_site
    assert (vs.fmu, vs.fmu_variables, vs.fmu_direct_feedthrough) == ("", {}, True)
    assert "fmu = \"\"" in config.dumps(config.default())
    with pytest.raises(ConfigError, match=r"fmu_variables\.v: expected a string"):
        config.parse({"vehicle_site": {"fmu_variables": {"v": 3}}})
