"""`idhil netcheck` on bad input: one line naming the problem and exit status 2, never a
traceback, before anything is sent (or, for a peer that never comes, after waiting for it)."""

import pytest

from idhil.runtime import cli
from idhil.runtime.broker.mosquitto import free_port

NOWHERE = "mqtt://127.0.0.1:1"  # nothing listens on port 1

BAD = [
    (["--site", "tractor", "--broker", NOWHERE],
     "'tractor' is not an end of P_batt_des (vehicle -> battery)"),
    (["--site", "engine", "--broker", NOWHERE], "'engine' is not an end of P_batt_des"),
    (["--site", "vehicle", "--link", "P_foo"], "no coupling link 'P_foo'"),
    (["--site", "vehicle", "--emulate", "uniform:3", "--broker", NOWHERE],
     "unknown delay model 'uniform'"),
    (["--site", "vehicle", "--emulate", "gamma:mean=40", "--broker", NOWHERE], "lacks std"),
    (["--site", "vehicle", "--loss", "1.5"], "must be in [0, 1)"),
    (["--site", "vehicle", "--seconds", "-1", "--broker", NOWHERE], "--seconds: must be"),
    (["--site", "battery", "--emulate", "const:40", "--broker", NOWHERE],
     "--emulate: for the probing end (vehicle)"),
    (["--site", "vehicle", "--out", "x", "--broker", NOWHERE], "--out: the battery end writes"),
    (["--site", "battery", "--wait", "0", "--broker", NOWHERE], "--wait: must be"),
    (["--site", "vehicle", "--seconds", "1e12", "--broker", NOWHERE], "--seconds: must be"),
    (["--site", "vehicle", "--seconds", "nan", "--broker", NOWHERE], "--seconds: must be"),
    (["--site", "battery", "--wait", "inf", "--broker", NOWHERE], "--wait: must be"),
    (["--site", "battery"], "no broker"),
    (["--site", "battery", "--broker", "http://x:1"], "must be mqtt://HOST:PORT"),
    (["--site", "battery", "--broker", NOWHERE], f"broker {NOWHERE}:"),
    (["--site", "vehicle", "--broker", NOWHERE, "--emulate", "const:40"], f"broker {NOWHERE}:"),
    (["/nonexistent/lab.toml", "--site", "battery"], "does not exist"),
    (["--site", "battery", "--broker", NOWHERE, "--out", "/proc/netcheck"], "/proc/netcheck"),
    (["--site", "vehicle", "--clock", "system", "--broker", NOWHERE],
     "--clock system needs --clock-bound-ms B"),
    (["--site", "vehicle", "--clock-bound-ms", "1", "--broker", NOWHERE],
     "--clock-bound-ms: only with --clock system"),
    (["--site", "vehicle", "--clock", "system", "--clock-bound-ms", "-1", "--broker", NOWHERE],
     "--clock-bound-ms: must be a positive number"),
    (["--site", "vehicle", "--clock", "system", "--clock-bound-ms", "nan", "--broker", NOWHERE],
     "--clock-bound-ms: must be a positive number"),
    (["--site", "battery", "--clock", "system", "--broker", NOWHERE],
     "--clock system: for the probing end (vehicle)"),
    (["--site", "vehicle", "--clock", "ntp", "--broker", NOWHERE], "invalid choice: 'ntp'"),
]


@pytest.mark.parametrize(("args", "problem"), BAD)
def test_bad_input_is_one_line_and_exit_2(capsys, args, problem):
    code = cli.main(["netcheck", *args])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert problem in lines[0]


def test_a_peer_that_never_comes_is_one_line_and_exit_2(tmp_path, capsys):
    ports = "\n".join(f"{s} = {free_port()}" for s in ("P_batt_des", "P_eng_dmd", "P_gen",
                                                       "P_batt"))
    cfg = tmp_path / "udp.toml"
    cfg.write_text(f'[realtime]\ndata_plane = "udp"\n[realtime.udp_ports]\n{ports}\n')
    code = cli.main(["netcheck", str(cfg), "--site", "battery", "--wait", "0.2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1] == ("idhil: error: nothing from the vehicle end within 0.2 s "
                       "(is `idhil netcheck ... --site vehicle` running?)")
    assert not any("Traceback" in line for line in err)
