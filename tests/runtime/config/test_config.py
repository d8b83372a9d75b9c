"""The config: the full default round-trips, bad files name the key, and no input at all can
make the loader raise anything but a ConfigError (property-based)."""

import contextlib
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from idhil.runtime.config import schema as config
from idhil.runtime.config.toml import ConfigError, to_table


def test_the_default_round_trips_through_toml():
    text = config.dumps(config.default())
    assert config.parse(tomllib.loads(text)) == config.default()


def test_the_rigs_are_as_they_are_by_default_and_ideal_on_request():
    assert config.default().rig.ideal is False
    assert config.parse({"rig": {"ideal": True}}).rig.ideal is True
    rig = tomllib.loads(config.dumps(config.default()))["rig"]
    # Every figure names its unit (or is a fraction or a switch).
    suffixes = ("_s", "_a", "_v", "_kg_m2", "_hz", "_nm_s", "_rad_s", "_nm", "_c", "_k")
    fractions = {"ideal", "speed_loop_damping", "soc0_variation", "engine_torque_variation"}
    assert all(k.endswith(suffixes) or k in fractions for k in rig), rig


@pytest.mark.parametrize(
    ("table", "problem"),
    [
        ({"pms": {"p_th1_w": "high"}}, "pms.p_th1_w: expected a number"),
        ({"pms": {"nope": 1}}, "pms.nope: unknown key"),
        ({"run": {"dt_s": 5.0}}, "run.dt_s"),
        ({"run": {"window_s": [10.0, 5.0]}}, "run.window_s"),
        ({"network": {"internet": {"delay": "magic:1"}}}, "network.internet"),
        ({"links": {"P_batt_des": {"network": "moon"}}}, "links.P_batt_des.network"),
        ({"ilc": {"law": "magic"}}, "ilc.law: unknown law"),
        ({"ilc": {"signals": ["P_nope"]}}, "ilc.signals"),
        ({"cell": {"ocv_points": [[0.5, 3.0], [0.1, 3.2]]}}, "cell"),
        ({"pack": {"series": 0}}, "pack.series"),
        ({"realtime": {"broker": "http://x"}}, "realtime.broker"),
        ({"realtime": {"data_plane": "udp"}}, "realtime.udp_ports"),
        ({"safety": {"stale_s": 0.0}}, "safety.stale_s"),
        ({"rig": {"dyno_inertia_kg_m2": 0.0}}, "rig.dyno_inertia_kg_m2: must be > 0"),
        ({"rig": {"torque_noise_nm": -1.0}}, "rig.torque_noise_nm: must be >= 0"),
        ({"rig": {"cell_temperature_c": 200.0}}, "rig.cell_temperature_c"),
        ({"rig": {"engine_torque_variation": 1.5}}, "rig.engine_torque_variation"),
        ({"rig": {"ideal": "yes"}}, "rig.ideal"),
        ({"engine": {"max_accel_rad_s2": 0.0}}, "engine.max_accel_rad_s2"),
    ],
)
def test_bad_values_name_the_key(table, problem):
    with pytest.raises(ConfigError, match=problem.replace("[", r"\[")):
        config.parse(table)


SECTIONS = to_table(config.default())
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
    st.text(max_size=20), st.lists(st.floats(-1e3, 1e3), max_size=4),
)


def leaf_keys(table: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in table.items():
        if isinstance(v, dict):
            out += leaf_keys(v, (*prefix, k))
        else:
            out.append((*prefix, k))
    return out


KEYS = leaf_keys(SECTIONS)


@st.composite
def mutated_tables(draw):
    table: dict = {}
    for path in draw(st.lists(st.sampled_from(KEYS), max_size=6)):
        node = table
        for part in path[:-1]:
            node = node.setdefault(part, {})
        value = draw(scalars)
        if value is not None:
            node[path[-1]] = value
    if draw(st.booleans()):
        table[draw(st.text(max_size=8))] = draw(scalars)
    return table


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(mutated_tables())
def test_no_table_makes_the_loader_raise_anything_but_config_error(table):
    with contextlib.suppress(ConfigError):
        config.parse(table)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_no_file_makes_the_loader_raise_anything_but_config_error(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("cfg") / "c.toml"
    f.write_text(text, encoding="utf-8")
    with contextlib.suppress(ConfigError):
        config.load(f)


def test_a_delay_trace_from_the_command_line_is_replayed_as_recorded(tmp_path):
    trace = tmp_path / "t.csv"
    trace.write_text("delay_ms\n" + "\n".join(["41.5", "", "39.25"] * 400) + "\n")
    cfg = config.with_overrides(config.default(), delay_trace=str(trace))
    assert config.default().network["internet"].spike_probability > 0  # the model's spikes
    # 20 000 samples: the model's 0.2 % spikes would touch ~27 of them
    delay, lost = cfg.network["internet"].path().draw(20_000, seed=1, run_index=0, stream=7)
    assert list(lost[:3]) == [False, True, False]
    assert set(delay[~lost]) == {41.5, 39.25}  # no spike, no drift added on top


def test_the_papers_setup_ships_as_a_preset():
    cfg = config.load("builtin:paper")
    assert (cfg.ilc.law, cfg.ilc.kp, cfg.ilc.signals) == ("p", 0.5, ("P_batt_des",))
    assert cfg.ilc.predictor == "none" and cfg.campaign.iterations == 15
    ringing = config.load("builtin:paper-ringing")
    assert (ringing.driver.kp_per_m_s, ringing.driver.ki_per_m) == (4.0, 1.0)
    assert ringing.ilc == cfg.ilc
    ours = config.load("builtin:ringing")
    assert ours.driver == ringing.driver and ours.ilc == config.default().ilc


def test_a_kind_reads_and_writes_as_the_string_the_toml_holds(tmp_path):
    from idhil.runtime.config.names import DataPlaneKind, Law, OverrunPolicy, PredictorSetting

    f = tmp_path / "k.toml"
    f.write_text('[ilc]\nlaw = "pd"\npredictor = "none"\n[ilc.override.P_gen]\nlaw = "p"\n'
                 '[realtime]\ndata_plane = "udp"\noverrun = "stop"\n[realtime.udp_ports]\n'
                 'P_batt_des = 5001\nP_eng_dmd = 5002\nP_gen = 5003\nP_batt = 5004\n')
    cfg = config.load(f)
    assert cfg.ilc.law is Law.PD and cfg.ilc.override["P_gen"].law is Law.P
    assert cfg.ilc.predictor is PredictorSetting.NONE
    assert cfg.realtime.data_plane is DataPlaneKind.UDP
    assert cfg.realtime.overrun is OverrunPolicy.STOP
    table = tomllib.loads(config.dumps(cfg))
    assert (table["ilc"]["law"], table["realtime"]["data_plane"]) == ("pd", "udp")
    assert type(table["ilc"]["law"]) is str


def test_an_unknown_kind_names_the_key_and_the_kinds(tmp_path):
    f = tmp_path / "k.toml"
    f.write_text('[realtime]\ndata_plane = "tcp"\n')
    with pytest.raises(ConfigError, match=r"realtime.data_plane: unknown data plane 'tcp' "
                                          r"\(expected one of mqtt, udp\)"):
        config.load(f)
