"""The sweep's progress: plain lines on a pipe, a live line on a terminal."""

import io
import os
import pty
import select

from idhil.runtime.sweep.progress import SweepProgress


def test_on_a_pipe_each_case_is_a_plain_line_with_the_counts():
    out = io.StringIO()
    p = SweepProgress(3, skipped=1, stream=out)
    p.case_done("run.seed=2", True, "", 4.25, "tcp://127.0.0.1:9")
    p.case_done("run.seed=3", False, "cycle x.csv does not exist", 0.1, "")
    p.tick(0)
    lines = out.getvalue().splitlines()
    assert lines == ["[2/3] run.seed=2: ok in 4.2 s on tcp://127.0.0.1:9",
                     "[3/3] run.seed=3: FAILED: cycle x.csv does not exist"]
    assert "\r" not in out.getvalue() and "\033" not in out.getvalue()
    assert p.status() == "sweep: 2 done, 0 running, 1 failed of 3"


def test_on_a_terminal_the_live_line_says_what_runs_and_the_time_left():
    leader, follower = pty.openpty()
    with os.fdopen(follower, "w") as tty:
        p = SweepProgress(4, stream=tty)
        p.case_done("a", True, "", 1.0, "")
        p.tick(2)
        p.close()
    chunks = []
    while select.select([leader], [], [], 0.5)[0]:
        try:
            chunks.append(os.read(leader, 4096))
        except OSError:  # the terminal's other end is closed: all read
            break
    os.close(leader)
    text = b"".join(chunks).decode()
    assert "\r\033[K" in text
    assert "sweep: 1 done, 2 running, 0 failed of 4, about" in text and "left" in text
