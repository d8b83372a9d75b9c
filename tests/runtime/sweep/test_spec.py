"""SWEEP.toml: parsing, checking every case before anything runs, and expanding the cases."""

import tomllib
from importlib.resources import files

import pytest

from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.toml import ConfigError
from idhil.runtime.sweep import spec as spec_mod


def parse(text: str, **kw):
    return spec_mod.parse(tomllib.loads(text), **kw)


def test_a_grid_is_every_combination_with_the_last_axis_fastest():
    s = parse('iterations = 2\n[grid]\n"run.seed" = [1, 2]\n'
              '"network.internet.delay" = ["const:50", "const:90"]\n')
    assert [c.values for c in s.cases] == [
        {"run.seed": 1, "network.internet.delay": "const:50"},
        {"run.seed": 1, "network.internet.delay": "const:90"},
        {"run.seed": 2, "network.internet.delay": "const:50"},
        {"run.seed": 2, "network.internet.delay": "const:90"},
    ]
    assert s.axes == ("run.seed", "network.internet.delay")
    c = s.cases[3]
    assert (c.cfg.run.seed, c.cfg.network["internet"].delay) == (2, "const:90")
    assert c.cfg.campaign.iterations == 2 and c.cfg.campaign.name == "case-003"


def test_nested_tables_are_dotted_keys_and_set_holds_for_every_case():
    s = parse('[set.run]\nwindow_s = [0.0, 30.0]\n[grid.ilc]\nkp = [0.3, 0.6]\n')
    assert s.axes == ("ilc.kp",)
    assert [c.cfg.ilc.kp for c in s.cases] == [0.3, 0.6]
    assert all(c.cfg.run.window_s == (0.0, 30.0) for c in s.cases)


def test_listed_cases_follow_the_grid_and_add_their_own_axes():
    s = parse('[grid]\n"run.seed" = [4]\n[[case]]\n"rig.ideal" = true\n'
              '[[case]]\n"run.cycle" = "builtin:stopgo"\n"run.seed" = 9\n')
    assert [c.index for c in s.cases] == [0, 1, 2]
    assert s.axes == ("run.seed", "rig.ideal", "run.cycle")
    assert s.cases[1].cfg.rig.ideal and s.cases[1].cfg.run.seed == 1
    assert s.cases[2].cfg.run.seed == 9


def test_a_sweep_without_axes_is_one_campaign_of_the_base():
    s = parse('base = "builtin:ringing"\n')
    assert len(s.cases) == 1 and s.cases[0].values == {}
    ringing = config_mod.load("builtin:ringing")
    assert s.cases[0].cfg.driver == ringing.driver
    assert s.iterations == ringing.campaign.iterations


def test_a_case_config_equals_the_same_keys_given_in_a_campaign_file(tmp_path):
    s = parse('[grid]\n"ilc.kp" = [0.25]\n"run.window_s" = [[0.0, 20.0]]\n')
    f = tmp_path / "c.toml"
    f.write_text("[ilc]\nkp = 0.25\n[run]\nwindow_s = [0.0, 20.0]\n")
    alone = config_mod.load(f)
    case = s.cases[0].cfg
    assert case.ilc == alone.ilc and case.run == alone.run and case.rig == alone.rig


@pytest.mark.parametrize("text, words", [
    ('iterations = -1\n', "iterations: expected a whole number >= 0"),
    ('iteration = 3\n', "iteration: unknown key"),
    ('replays = 1\n', "replays: 1 run"),
    ('[grid]\n"run.seed" = 3\n', "grid.run.seed: expected a non-empty list"),
    ('[grid]\n"run.seed" = []\n', "grid.run.seed: expected a non-empty list"),
    ('[grid]\n"run.sed" = [1]\n', "run.sed: unknown key"),
    ('[grid]\n"ilc.kp" = ["high"]\n', "ilc.kp: expected a number"),
    ('[[case]]\n"run.window_s" = [5.0, 1.0]\n', "run.window_s"),
    ('[set]\n"run.seed.x" = 1\n', "run.seed is a value"),
    ('base = "builtin:nope"\n', "no built-in config 'nope'"),
    ('grid = 3\n', "grid: expected a table"),
    ('case = 3\n', "case: expected [[case]] tables"),
    ('name = "a/b"\n', "name: 'a/b' is not a folder name"),
])
def test_a_bad_sweep_is_one_line_naming_the_key(text, words):
    with pytest.raises(ConfigError) as err:
        parse(text)
    assert words in str(err.value)
    assert "\n" not in str(err.value)


def test_a_bad_case_is_named_by_its_index_and_values():
    with pytest.raises(ConfigError, match=r"case 1 \(ilc.kp=-1\)"):
        parse('[grid]\n"ilc.kp" = [0.5, -1]\n')


def test_load_names_the_file_and_finds_a_base_beside_it(tmp_path):
    (tmp_path / "base.toml").write_text("[run]\nseed = 77\n")
    f = tmp_path / "s.toml"
    f.write_text('base = "base.toml"\n[grid]\n"ilc.kp" = [0.1]\n')
    s = spec_mod.load(f)
    assert s.name == "s" and s.cases[0].cfg.run.seed == 77
    f.write_text("[grid\n")
    with pytest.raises(ConfigError, match="is not valid TOML"):
        spec_mod.load(f)
    with pytest.raises(ConfigError, match="does not exist"):
        spec_mod.load(tmp_path / "missing.toml")


def test_the_identity_changes_with_any_case_and_not_otherwise():
    a = parse('[grid]\n"run.seed" = [1, 2]\n')
    assert a.identity() == parse('[grid]\n"run.seed" = [1, 2]\n').identity()
    assert a.identity() != parse('[grid]\n"run.seed" = [1, 3]\n').identity()
    assert a.identity() != parse('iterations = 2\n[grid]\n"run.seed" = [1, 2]\n').identity()


def test_the_shipped_example_is_a_valid_small_sweep():
    text = files("idhil.runtime.sweep").joinpath("example.toml").read_text()
    s = parse(text)
    assert len(s.cases) == 5 and s.replays >= 2
    assert all(c.cfg.run.window_s[1] - c.cfg.run.window_s[0] <= 60 for c in s.cases)
