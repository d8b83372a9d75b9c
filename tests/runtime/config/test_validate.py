"""A configuration that would let a rig exceed its rating, or that makes no physical sense, is
refused with one line naming the key (issue: validation stops short of what protects the rig)."""

from __future__ import annotations

import pytest

from idhil.runtime.config import schema as config
from idhil.runtime.config.toml import ConfigError

BAD = [
    ({"safety": {"cell_i_max_a": 1e9}}, "safety.cell_i_max_a: 1e+09 A is beyond the rating"),
    ({"safety": {"cell_i_max_a": 150.0}}, "the cell discharges at most 120 A"),
    ({"safety": {"cell_i_min_a": 10.0}}, "safety.cell_i_min_a"),
    ({"safety": {"cell_i_min_a": -200.0}}, "the cell charges at most 30 A"),
    ({"safety": {"cell_v_min": 3.7, "cell_v_max": 3.0}}, "safety.cell_v_min: must be below"),
    ({"safety": {"cell_v_max": 70.0}}, "must lie in the cycler's range 0-60 V"),
    ({"safety": {"cell_v_min": 2.5}}, "must contain the cell's 2-3.6 V"),
    ({"safety": {"dyno_max_torque_nm": -5.0}}, "safety.dyno_max_torque_nm"),
    ({"safety": {"dyno_max_torque_nm": 2000.0}}, "within the rating (880 N m"),
    ({"safety": {"dyno_max_speed_rad_s": 1e4}}, "safety.dyno_max_speed_rad_s"),
    ({"safety": {"dyno_max_accel_rad_s2": -1.0}}, "safety.dyno_max_accel_rad_s2: must be > 0"),
    ({"safety": {"dyno_max_torque_rate_nm_s": 0.0}}, "dyno_max_torque_rate_nm_s: must be > 0"),
    ({"safety": {"cell_i_rate_a_s": -3.0}}, "safety.cell_i_rate_a_s: must be > 0"),
    ({"safety": {"ramp_s": 0.0}}, "safety.ramp_s: 0.0 s is outside 0.01-10 s"),
    ({"safety": {"heartbeat_s": 1e300}}, "safety.heartbeat_s"),
    ({"safety": {"hold_s": -0.1}}, "safety.hold_s: must be in 0-10 s"),
    ({"battery": {"cycler_i_max_a": -1.0}}, "battery.cycler_i_max_a: must be > 0"),
    ({"battery": {"cycler_v_min": 60.0, "cycler_v_max": 5.0}}, "battery.cycler_v_min"),
    ({"vehicle": {"curb_mass_kg": -14403.0}}, "vehicle.curb_mass_kg: must be > 0"),
    ({"vehicle": {"payload_kg": -1.0}}, "vehicle.payload_kg: must be >= 0"),
    ({"vehicle": {"drag_coefficient": -0.7}}, "vehicle.drag_coefficient"),
    ({"pack": {"series": 0}}, "pack.series: must be > 0"),
    ({"pack": {"parallel": -13}}, "pack.parallel: must be > 0"),
    ({"engine": {"full_load_nm": [400.0, 800.0]}}, "engine.full_load_nm: needs one torque per"),
    ({"engine": {"full_load_rpm": [700, 1000, 900, 1800, 2000, 2400, 2800, 3000, 3300]}},
     "engine.full_load_rpm: must be increasing"),
    ({"cell": {"v_min": 3.7}}, "cell.v_min"),
    ({"cell": {"ocv_points": [[0.0, 3.0], [0.5, 2.0], [1.0, 3.5]]}}, "cell.ocv_points"),
    ({"motor": {"cont_torque_nm": 3000.0}}, "motor.cont_torque_nm: must not exceed"),
    ({"pms": {"p_th1_w": 2e5}}, "pms.p_th1_w"),
    ({"run": {"seed": -1}}, "run.seed: must be in 0..2^63-1"),
    ({"campaign": {"iterations": 10**9}}, "campaign.iterations"),
    ({"campaign": {"name": "../elsewhere"}}, "campaign.name"),
    ({"realtime": {"broker": "mqtt://127.0.0.1:99999"}}, "realtime.broker"),
    ({"realtime": {"broker": "http://127.0.0.1:1883"}}, "must be mqtt://HOST:PORT"),
    ({"realtime": {"udp_ports": {"P_gen": 70000}}}, "port 70000 is not in 1-65535"),
    ({"realtime": {"udp_ports": {"P_gen": 0}}}, "port 0 is not in 1-65535"),
    ({"realtime": {"live_ports": {"tractor": 8765}}}, "realtime.live_ports.tractor: no such site"),
    ({"realtime": {"live_ports": {"vehicle": 0}}}, "live_ports.vehicle: port 0 is not in 1-65535"),
    ({"realtime": {"live_every": 0}}, "realtime.live_every: must be >= 1 step"),
    ({"realtime": {"live_host": " "}}, "realtime.live_host"),
    ({"realtime": {"password_file": "/nonexistent/pw"}},
     "realtime.password_file: no such file: /nonexistent/pw"),
    ({"realtime": {"ca_file": "/nonexistent/ca.crt"}}, "realtime.ca_file"),
    ({"sites": {"battery": {"cycler": "ftp://127.0.0.1:21"}}},
     "sites.battery.cycler: unknown scheme 'ftp'"),
    ({"sites": {"battery": {"cycler": "tcp://127.0.0.1:99999"}}}, "sites.battery.cycler"),
    ({"sites": {"engine": {"dyno_ak": "tcp://127.0.0.1:4001"}}},
     "a dynamometer needs both dyno_ak"),
    ({"sites": {"engine": {"dyno_ak": "tcp://h:1", "dyno_can": "can://nope/x"}}},
     "sites.engine.dyno_can"),
    ({"network": {"internet": {"delay": "const:1e12"}}}, "network.internet"),
    ({"ilc": {"first_gain": 0.0}}, "ilc.first_gain: must be in (0, 1]"),
    ({"ilc": {"first_gain": 1.5}}, "ilc.first_gain: must be in (0, 1]"),
    ({"vehicle_site": {"forecast_generator_lag_s": -0.1}},
     "vehicle_site.forecast_generator_lag_s: must be >= 0"),
    ({"vehicle_site": {"forecast_generator_filter_s": -0.01}},
     "vehicle_site.forecast_generator_filter_s: must be >= 0"),
    ({"vehicle_site": {"command_generator_filter_s": -0.01}},
     "vehicle_site.command_generator_filter_s: must be >= 0"),
    ({"ilc": {"forecast_error_horizon_ms": -1.0}},
     "ilc.forecast_error_horizon_ms: must be >= 0"),
]


@pytest.mark.parametrize(("table", "problem"), BAD)
def test_a_config_beyond_the_ratings_or_without_physical_sense_is_refused(table, problem):
    with pytest.raises(ConfigError) as err:
        config.parse(table)
    assert problem in str(err.value)
    assert "\n" not in str(err.value)


def test_the_default_config_and_its_limits_are_within_the_ratings():
    cfg = config.load(None)
    assert cfg.safety.cell_i_max_a <= cfg.cell.i_max_discharge_a
    assert cfg.safety.dyno_max_torque_nm <= max(cfg.engine.full_load_nm)


def test_files_that_exist_are_accepted(tmp_path):
    pw = tmp_path / "pw"
    pw.write_text("secret\n")
    assert config.parse({"realtime": {"password_file": str(pw)}}).realtime.password_file
