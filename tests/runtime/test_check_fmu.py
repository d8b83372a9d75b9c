"""`idhil check` with an FMU vehicle: a usable FMU is reported with what was found; a bad
one (not an FMU, the wrong kind, a missing variable, a unit mismatch, a failing doStep) is
one line naming `vehicle_site.fmu` and exit status 2, never a traceback or a hang. A relative
`fmu` path is the config file's; a predictor that cannot run on the FMU's outputs is said in
one line, by `check` and by the campaign."""

import logging
import shutil
import subprocess
import sys

import pytest

from idhil.runtime import cli
from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.config import schema as config


def config_for(tmp_path, fmu, extra: str = "") -> str:
    f = tmp_path / "fmu.toml"
    f.write_text(f'[run]\nwindow_s = [0.0, 5.0]\n[vehicle_site]\nfmu = "{fmu}"\n{extra}')
    return str(f)


def test_check_reports_a_usable_fmu(tmp_path, capsys, fmus):
    assert cli.main(["check", config_for(tmp_path, fmus["vehicle3"])]) == 0
    out = capsys.readouterr().out
    assert "ok  vehicle_site.fmu: IdhilVehicle3.fmu: FMI 3.0 co-simulation" in out
    assert "a trial step ran" in out


def not_a_zip(tmp_path):
    f = tmp_path / "x.fmu"
    f.write_text("text")
    return f


BAD = [
    (not_a_zip, "", "is not an FMU (not a zip archive)"),
    ("decay_me3", "", "offers model exchange only"),
    ("nobrake2", "", "has no variable 'F_brake'"),
    ("vehicle2", '[vehicle_site.fmu_variables]\nv = "speed"\n', "has no variable 'speed'"),
    ("badunits2", "", "is in 'A' (A^1), not a quantity of W: idhil cannot convert it; "),
    ("stateless2", "", "canGetAndSetFMUstate is false"),
    ("fails2", "", "doStep failed at t = 0.000 s"),
]


@pytest.mark.parametrize(("fmu", "extra", "problem"), BAD)
def test_check_refuses_a_bad_fmu_in_one_line_with_exit_2(tmp_path, capsys, fmus, fmu, extra,
                                                           problem):
    path = fmu(tmp_path) if callable(fmu) else fmus[fmu]
    assert cli.main(["check", config_for(tmp_path, path, extra)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("idhil: error: ") and "vehicle_site.fmu" in lines[0]
    assert problem in lines[0]


@pytest.mark.slow
def test_the_real_process_refuses_a_failing_fmu_without_a_traceback(tmp_path, fmus):
    proc = subprocess.run(
        [sys.executable, "-m", "idhil.runtime.cli", "check", config_for(tmp_path, fmus["fails2"])],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "doStep failed" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_relative_fmu_path_is_taken_from_the_config_files_folder(tmp_path, capsys, fmus,
                                                                    monkeypatch):
    lab = tmp_path / "lab"
    (lab / "models").mkdir(parents=True)
    shutil.copy(fmus["vehicle2"], lab / "models" / "vehicle.fmu")
    cfg = lab / "fmu.toml"
    cfg.write_text('[run]\nwindow_s = [0.0, 5.0]\n[ilc]\npredictor = "none"\n'
                   '[vehicle_site]\nfmu = "models/vehicle.fmu"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert cli.main(["check", str(cfg)]) == 0
    assert "ok  vehicle_site.fmu: vehicle.fmu: FMI 2.0" in capsys.readouterr().out
    frozen = config.load(cfg).vehicle_site.fmu
    assert frozen == str(lab / "models" / "vehicle.fmu")  # absolute: campaign.toml keeps it


def test_check_says_in_one_line_when_the_predictor_cannot_run_on_the_fmus_outputs(
        tmp_path, capsys, fmus):
    # The default predictor is the vehicle's forecast, which the test FMU does not make.
    assert cli.main(["check", config_for(tmp_path, fmus["vehicle2"])]) == 0
    notes = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("note")]
    assert notes == [
        "note  ilc.predictor: IdhilVehicle2.fmu has no output mapped to P_batt_des_forecast: "
        "the forecast predictor of P_batt_des cannot run, and its receiver holds the newest "
        "sample instead (no prediction; learning corrects from run 1 on); map "
        "vehicle_site.fmu_variables.P_batt_des_forecast to the FMU's forecast, or set "
        'ilc.predictor = "extrapolate"']


def test_the_campaign_says_it_too_and_the_built_in_vehicle_draws_no_note(tmp_path, fmus,
                                                                          caplog):
    cfg = config.load(config_for(tmp_path, fmus["vehicle2"]))
    with caplog.at_level(logging.WARNING, logger="idhil.runtime.campaign.campaign"):
        Campaign.create(cfg, tmp_path / "with-fmu")
        Campaign.create(config.default(), tmp_path / "built-in")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and lines[0].startswith("ilc.predictor: IdhilVehicle2.fmu has no")
