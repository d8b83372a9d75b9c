"""A clean real-time campaign says only what idhil says: its stderr, line by line, is the
live table, idhil's own console lines and idhil's own log records; no traceback (asyncio's
`add_writer ... Bad file descriptor` at the MQTT client's teardown was one) and no line of a
library underneath (numexpr's INFO line at start-up was one)."""

import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # a real-time campaign: site processes and a real broker

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]
LOG_LINE = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3} [A-Z]+ (\S+): ")
# What idhil prints on stderr itself: the campaign's header, the live table's head, rows
# and notes, the real-time progress line, the report's path, how to press the e-stop.
OWN_LINES = [re.compile(p) for p in (
    r"^real-time campaign \S+ \(local sites\)$",
    r"^\s+iter\s+E/E0\s",
    r"^\s+\d+\s+(\d+\.\d+|aborted)(\s|$)",
    r"^  (run \d+ aborted|guard|warning): ",
    r"^run \d+: step \d+/\d+ ",
    r"^report: \S+report\.html$",
    r"^e-stop: idhil estop \S+estop\.toml$",  # how to press on the private broker
    r"^live view of \w+: ",
    r"^operator console: ",
)]


def foreign(line: str) -> bool:
    log = LOG_LINE.match(line)
    if log is not None:
        return not log.group(1).startswith("idhil.")
    return not any(p.search(line) for p in OWN_LINES)


def test_a_foreign_line_is_told_from_idhils_own():
    assert foreign("2026-12-21T19:26:30.671 INFO numexpr.utils: NumExpr defaulting to 2")
    assert foreign("2026-12-21T19:27:31.227 ERROR asyncio: Exception in callback")
    assert foreign("Traceback (most recent call last):")
    assert foreign("OSError: [Errno 9] Bad file descriptor")
    assert not foreign("2026-12-21T19:27:31.227 WARNING idhil.runtime.realtime.coordinator: x")
    assert not foreign("       0    0.9969       0.591          0.656       4.4")
    assert not foreign("report: /tmp/o/case-study/report.html")


def test_a_clean_real_time_campaign_prints_only_idhils_own_lines(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[ilc]\nsignals = ["P_batt_des"]\n[rig]\nideal = true\n')
    proc = subprocess.run(
        [*IDHIL, "campaign", str(cfg), "--realtime", "--window", "0:2", "--iterations", "1",
         "--auto", "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stderr.splitlines()
    assert any(line.startswith("report: ") for line in lines), proc.stderr
    assert [line for line in lines if foreign(line)] == [], proc.stderr[-3000:]
