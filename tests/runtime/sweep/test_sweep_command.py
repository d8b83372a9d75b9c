"""`idhil sweep` on the command line: its example, and bad input as one line and exit 2."""

import sys
import tomllib

import pytest

from idhil.runtime import cli
from idhil.runtime.sweep import engine


def run(capsys, *args):
    code = cli.main(["sweep", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_example_is_a_commented_sweep_file(capsys):
    code, out, err = run(capsys, "--example")
    assert code == 0 and err == ""
    assert out.startswith("#") and "[grid]" in out
    assert tomllib.loads(out)["iterations"] >= 1


@pytest.mark.parametrize("text, words", [
    ('[grid]\n"ilc.kp" = "fast"\n', "grid.ilc.kp: expected a non-empty list"),
    ('[[case]]\n"links.P_batt.network" = 3\n', "case 0"),
    ("[grid\n", "is not valid TOML"),
])
def test_a_bad_sweep_file_is_one_line_and_exit_2_before_anything_runs(capsys, tmp_path,
                                                                      text, words):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    code, out, err = run(capsys, str(f), "--out", str(tmp_path / "o"))
    assert code == 2 and out == ""
    assert err.startswith("idhil: error: ") and words in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_no_sweep_file_says_how_to_get_one(capsys):
    code, _, err = run(capsys)
    assert code == 2 and "--example" in err


def test_a_sweep_without_dask_exits_2_naming_the_extra(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    f = tmp_path / "s.toml"
    f.write_text('[grid]\n"run.seed" = [1]\n')
    code, _, err = run(capsys, str(f), "--out", str(tmp_path / "o"))
    assert code == 2 and "idhil[sweep]" in err and err.count("\n") == 1


def test_workers_and_a_scheduler_together_are_refused():
    with pytest.raises(engine.SweepError, match="--workers sizes a local cluster"):
        engine.Engine("tcp://127.0.0.1:8786", 2)


def test_workers_must_be_at_least_one(capsys, tmp_path):
    code, _, err = run(capsys, "x.toml", "--workers", "0")
    assert code == 2 and "must be >= 1" in err
