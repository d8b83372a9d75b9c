"""The command line: the JSON contract, and bad input as one clear line with exit status 2."""

import json
import socket
import subprocess
import sys
import tomllib

import pytest

from idhil.runtime import cli

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]


def idhil(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([*IDHIL, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.mark.slow
def test_config_default_is_the_full_config_and_loads_back(tmp_path):
    out = idhil("config", "default")
    assert out.returncode == 0
    table = tomllib.loads(out.stdout)
    assert table["pms"]["p_th1_w"] == 16700.0
    assert table["network"]["internet"]["delay"].startswith("gamma:mean=70")
    f = tmp_path / "c.toml"
    f.write_text(out.stdout)
    again = idhil("campaign", str(f), "--window", "0:5", "--iterations", "0", "--json",
                  "--out", str(tmp_path / "o"))
    assert again.returncode == 0, again.stderr


@pytest.mark.slow
def test_baseline_campaign_reports_the_json_contract(tmp_path):
    out = idhil("campaign", "--iterations", "0", "--window", "0:20", "--json",
                "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert set(result) >= {"iterations", "reduction", "wall_s", "simulated_s", "realtime_factor"}
    (it,) = result["iterations"]
    assert set(it) == {"index", "E", "E_ratio", "E_ratio_internet", "floor_ratio", "signals",
                       "reference_rms", "aborted"}
    assert it["index"] == 0 and it["aborted"] is False
    assert it["E_ratio"] == pytest.approx(1.0)
    assert it["E_ratio_internet"] == pytest.approx(1.0) and it["floor_ratio"] is None
    assert set(it["signals"]) == {"P_batt_des", "P_eng_dmd", "P_gen", "P_batt"}
    assert all(set(v) == {"norm", "rms"} for v in it["signals"].values())
    assert it["reference_rms"]["P_batt"] > 0
    assert result["simulated_s"] == pytest.approx(20.0)
    assert result["realtime_factor"] > 10


def write(tmp_path, name: str, text: str) -> str:
    f = tmp_path / name
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text(text)
    return str(f)


BAD = [
    (["campaign", "--cycle", "/nonexistent/cycle.csv"], "does not exist"),
    (["campaign", "--cycle", "@bad_cycle"], "no 'speed_kph' column"),
    (["campaign", "--cycle", "@nonmono_cycle"], "is not after"),
    (["campaign", "--law", "magic"], "invalid choice: 'magic'"),
    (["campaign", "--delay", "uniform:3"], "unknown delay model 'uniform'"),
    (["campaign", "--delay", "gamma:mean=70"], "lacks std"),
    (["campaign", "--delay-trace", "/nonexistent/trace.csv"], "does not exist"),
    (["campaign", "--delay-trace", "@bad_trace"], "no 'delay_ms' header"),
    (["campaign", "--window", "60:10"], "T1 must be greater"),
    (["campaign", "--window", "abc"], "is not T0:T1"),
    (["campaign", "--window", "0:99999"], "outside cycle"),
    (["campaign", "--loss", "1.5"], "must be in [0, 1)"),
    (["campaign", "--iterations", "-1"], "must be >= 0"),
    (["campaign", "/nonexistent/config.toml"], "does not exist"),
    (["campaign", "@bad_key_config"], "pms.p_th9_w: unknown key"),
    (["campaign", "@bad_type_config"], "pms.p_th1_w: expected a number"),
    (["campaign", "@bad_toml"], "not valid TOML"),
    (["campaign", "--resume", "/nonexistent/campaign"], "not a campaign folder"),
    (["report", "/nonexistent/campaign"], "not a campaign folder"),
    (["nosuchcommand"], "invalid choice"),
    (["run", "/nonexistent/config.toml", "--site", "vehicle"], "does not exist"),
    (["run", "@bad_key_config", "--site", "vehicle", "--broker", "mqtt://127.0.0.1:1"],
     "pms.p_th9_w: unknown key"),
    (["run", "@empty_config", "--site", "vehicle"], "no broker"),
    (["run", "@empty_config", "--site", "tractor", "--broker", "mqtt://127.0.0.1:1"],
     "no site 'tractor'"),
    (["run", "@empty_config", "--site", "vehicle", "--broker", "http://x:1"],
     "must be mqtt://HOST:PORT"),
    (["standin", "dyno", "--listen", "bogus://x"], "bogus"),
    (["standin", "lathe", "--listen", "tcp://127.0.0.1:0"], "invalid choice: 'lathe'"),
    (["standin", "dyno", "--seed", "-1", "--listen", "tcp://127.0.0.1:0"], "--seed: -1 must"),
    (["check", "@bad_type_config"], "pms.p_th1_w: expected a number"),
    (["check", "@unreachable_rig", "--probe"], "sites.battery.cycler"),
    (["estop", "@empty_config"], "no broker"),
    (["secure", "init", "@nonempty_dir"], "is not empty"),
    (["secure", "init", "@fresh_dir", "--port", "70000"], "port"),
    (["run", "@empty_config", "--site", "vehicle", "--broker", "mqtt://127.0.0.1:1", "--live",
      "70000"], "port 70000 is not in 1-65535"),
    (["campaign", "--realtime", "--broker", "mqtt://127.0.0.1:1", "--live", "8765"],
     "--live serves the sites this command starts"),
    (["campaign", "--realtime", "--live", "65535"], "the sites need 3 ports"),
    (["campaign", "builtin:nope"], "no built-in config 'nope' (one of paper"),
    (["campaign", "--realtime", "--console", "lab-pc:8080"], "'lab-pc' is not an IP address"),
    (["campaign", "--realtime", "--console", "99999"], "port 99999 is not in 1..65535"),
]


def bad_files(tmp_path) -> dict[str, str]:
    return {
        "@bad_cycle": write(tmp_path, "c.csv", "time_s,speed\n0,0\n1,2\n"),
        "@nonmono_cycle": write(tmp_path, "m.csv", "time_s,speed_kph\n0,0\n5,2\n3,1\n"),
        "@bad_trace": write(tmp_path, "t.csv", "latency\n3\n"),
        "@bad_key_config": write(tmp_path, "k.toml", "[pms]\np_th9_w = 1.0\n"),
        "@bad_type_config": write(tmp_path, "t.toml", "[pms]\np_th1_w = 'high'\n"),
        "@bad_toml": write(tmp_path, "b.toml", "[pms\n"),
        "@empty_config": write(tmp_path, "e.toml", ""),
        "@unreachable_rig": write(tmp_path, "r.toml",
                                  '[sites.battery]\ncycler = "tcp://127.0.0.1:1"\n'),
        "@nonempty_dir": write(tmp_path, "full/x", "x") and str(tmp_path / "full"),
        "@fresh_dir": str(tmp_path / "fresh"),
    }


def bad_argv(tmp_path, args: list[str]) -> list[str]:
    files = bad_files(tmp_path)
    return [files.get(a, a) for a in args] + ["--out", str(tmp_path / "o")] * (
        args[0] == "campaign" and "--resume" not in args
    )


@pytest.mark.parametrize(("args", "problem"), BAD)
def test_bad_input_is_one_clear_line_and_exit_2(tmp_path, capsys, args, problem):
    code = cli.main(bad_argv(tmp_path, args))
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert problem in lines[0]


@pytest.mark.slow
@pytest.mark.parametrize(("args", "problem"), [BAD[0], BAD[3], BAD[14], BAD[24], BAD[30]])
def test_the_real_process_exits_2_with_one_line_and_no_traceback(tmp_path, args, problem):
    out = idhil(*bad_argv(tmp_path, args))
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().count("\n") == 0 and problem in out.stderr
    assert "Traceback" not in out.stderr


def test_a_site_whose_live_view_port_is_taken_exits_2_with_one_line(tmp_path, capsys):
    cfg = write(tmp_path, "e.toml", "")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = cli.main(["run", cfg, "--site", "battery", "--broker", "mqtt://127.0.0.1:1",
                         "--live", str(port), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert f"live view on 127.0.0.1:{port}" in err and "in use" in err


def test_a_usage_error_carries_one_prefix_naming_the_subcommand(capsys):
    code = cli.main(["campaign", "--law", "magic"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("idhil campaign: error: argument --law: invalid choice: 'magic'"), err
    assert err.count("idhil") == 1, err


def test_an_error_after_parsing_says_idhil_once(tmp_path, capsys):
    code = cli.main(["report", str(tmp_path / "nothing")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("idhil: error: ") and err.count("idhil") == 1, err


def test_every_option_of_every_subcommand_has_a_help_text():
    import argparse

    def bare(parser: argparse.ArgumentParser, name: str) -> list[str]:
        out = []
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, p in action.choices.items():
                    out += bare(p, f"{name} {sub}")
            elif not action.help:
                out.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
        return out

    assert bare(cli.build_parser(), "idhil") == []


def test_a_refused_connection_is_one_line_not_a_traceback(capsys):
    # An OSError without a file name (here: nothing listens on port 1) is bad input too.
    code = cli.main(["estop", "--broker", "mqtt://127.0.0.1:1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and err.startswith("idhil: error: "), err


def test_the_cli_logs_for_idhil_and_leaves_third_party_info_unprinted(monkeypatch, capsys):
    import argparse
    import logging

    # As in a fresh process: no handler on the root logger (pytest installs its own).
    monkeypatch.setattr(logging.root, "handlers", [])
    monkeypatch.setattr(logging.root, "level", logging.WARNING)
    idhil_logger = logging.getLogger("idhil")
    monkeypatch.setattr(idhil_logger, "handlers", [])
    handler = cli.configure_logging(argparse.Namespace(command="run"))  # unattended: INFO
    try:
        logging.getLogger("numexpr.utils").info("NumExpr defaulting to 2 threads.")
        logging.getLogger("idhil.runtime.realtime.site_process").info("site ready")
    finally:
        idhil_logger.removeHandler(handler)
    err = capsys.readouterr().err
    assert "NumExpr" not in err
    assert "INFO idhil.runtime.realtime.site_process: site ready" in err


def test_a_command_leaves_no_log_handler_behind_when_it_is_done(tmp_path, capsys):
    import logging

    before = list(logging.getLogger("idhil").handlers)
    for _ in range(2):
        assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert logging.getLogger("idhil").handlers == before


def test_a_console_whose_port_is_taken_exits_2_with_one_line(tmp_path, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = cli.main(["campaign", "--realtime", "--broker", "mqtt://127.0.0.1:1",
                         "--window", "0:2", "--console", str(port), "--out",
                         str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith("idhil: error: "), err
    assert f"console cannot listen on 127.0.0.1:{port}" in err[-1] and "in use" in err[-1]
