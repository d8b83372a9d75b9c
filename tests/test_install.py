"""A rig site installs idhil without the extras (no matplotlib, asammdf, pyarrow): a fresh
venv, `pip install .` (not editable) from this machine's package registry, and the commands a
rig site runs work there; what needs an extra says which, in one line."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "bridges", "runtime", "sim", "ilc")
EXTRAS_ONLY = ("matplotlib", "asammdf", "pyarrow")


@pytest.fixture(scope="module")
def bare_venv(tmp_path_factory) -> Path:
    """A venv with `pip install .` of a copy of the sources (so the build leaves nothing in
    the work tree), without any extra."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(ROOT / name, src / name)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    done = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q",
         "--disable-pip-version-check", str(src)],
        capture_output=True, text=True, timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return venv


def idhil(venv: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(venv / "bin" / "idhil"), *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


@pytest.mark.slow
def test_without_the_extras_a_rig_site_has_version_check_and_config(bare_venv):
    py = str(bare_venv / "bin" / "python")
    for module in EXTRAS_ONLY:  # the premise: none of the extras came along
        probe = subprocess.run([py, "-c", f"import {module}"], capture_output=True)
        assert probe.returncode != 0, f"{module} was installed without its extra"
    out = idhil(bare_venv, "--version")
    assert out.returncode == 0 and out.stdout == f"idhil {version('idhil')}\n"
    out = idhil(bare_venv, "check")
    assert out.returncode == 0, out.stderr
    assert "ok  config: valid" in out.stdout
    out = idhil(bare_venv, "config", "default")
    assert out.returncode == 0 and out.stdout.startswith("# idhil configuration")
    assert tomllib.loads(out.stdout)["pms"]["p_th1_w"] == 16700.0


@pytest.mark.slow
def test_the_installed_distribution_says_its_license_and_carries_its_text(bare_venv, tmp_path):
    py = str(bare_venv / "bin" / "python")
    probe = subprocess.run(
        [py, "-c", "from importlib.metadata import distribution as d; m = d('idhil'); "
         "print(m.metadata['License-Expression']); "
         "print(m.read_text('licenses/LICENSE').splitlines()[0].strip())"],
        capture_output=True, text=True, timeout=60, cwd=tmp_path)  # not the work tree's egg-info
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.splitlines() == ["Apache-2.0", "Apache License"]


@pytest.mark.slow
def test_without_the_extras_the_site_standin_and_estop_commands_run(bare_venv, tmp_path):
    empty = tmp_path / "site.toml"
    empty.write_text("")
    for command in (["run", str(empty), "--site", "battery"], ["estop", str(empty)]):
        out = idhil(bare_venv, *command)  # as far as a missing broker lets them
        assert out.returncode == 2 and "no broker" in out.stderr, (command, out.stderr)
    standin = subprocess.Popen(
        [str(bare_venv / "bin" / "idhil"), "standin", "cycler", "--listen", "tcp://127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [standin.stdout.readline() for _ in range(2)]
        assert lines[0].startswith("listening tcp://127.0.0.1:0 tcp://127.0.0.1:"), lines
        assert lines[1].startswith("ready"), lines
    finally:
        standin.send_signal(signal.SIGTERM)
        standin.wait(timeout=30)


@pytest.mark.slow
def test_without_the_extras_a_campaign_reports_without_plots_and_says_so(bare_venv, tmp_path):
    out = idhil(bare_venv, "campaign", "--window", "0:5", "--iterations", "0",
                "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    warnings = [ln for ln in out.stderr.splitlines() if "WARNING" in ln]
    assert len(warnings) == 1 and "pip install 'idhil[report]'" in warnings[0]
    root = tmp_path / "case-study"
    page = (root / "report.html").read_text()
    assert "No plots: matplotlib is not installed" in page
    assert not list(root.glob("*.png"))
    # CSV needs no extra; MDF4 names the one it needs.
    out = idhil(bare_venv, "export", str(root), "--format", "csv", "--iteration", "0")
    assert out.returncode == 0 and out.stdout.split() == [
        str(root / "export" / "iter-000.csv"), str(root / "export" / "iter-000.json")], out.stderr
    out = idhil(bare_venv, "export", str(root), "--format", "mdf")
    assert out.returncode == 2
    assert out.stderr == "idhil: error: MDF export needs asammdf: pip install 'idhil[export]'\n"
