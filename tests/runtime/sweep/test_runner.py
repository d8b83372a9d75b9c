"""The sweep's folder: made once, recognised when resumed, refused when it is another's."""

import tomllib

import pytest

from idhil.runtime.sweep import spec as spec_mod
from idhil.runtime.sweep.engine import SweepError
from idhil.runtime.sweep.runner import prepare, tasks


def spec(text: str):
    return spec_mod.parse(tomllib.loads(text), "s")


def test_a_folder_is_the_sweep_it_was_made_for_and_no_other(tmp_path):
    src = tmp_path / "s.toml"
    src.write_text('[grid]\n"run.seed" = [1, 2]\n')
    one = spec(src.read_text())
    out = tmp_path / "out"
    prepare(one, out, src)
    assert (out / "sweep.toml").read_text() == src.read_text()
    prepare(one, out, src)  # the same sweep again: resumed
    with pytest.raises(SweepError, match="holds another sweep"):
        prepare(spec('[grid]\n"run.seed" = [1, 3]\n'), out, src)
    other = tmp_path / "busy"
    other.mkdir()
    (other / "x").write_text("")
    with pytest.raises(SweepError, match="not this sweep"):
        prepare(one, other, src)


def test_each_case_runs_in_its_own_folder_of_the_sweep(tmp_path):
    s = spec('iterations = 1\nreplays = 2\n[grid]\n"run.seed" = [5, 6]\n')
    ts = tasks(s, tmp_path / "o")
    assert [t.folder for t in ts] == [str((tmp_path / "o" / f"case-00{i}").resolve())
                                      for i in range(2)]
    assert [t.cfg.run.seed for t in ts] == [5, 6]
    assert all(t.iterations == 1 and t.replays == 2 for t in ts)
    assert ts[0].cfg.campaign.out == str((tmp_path / "o").resolve())
