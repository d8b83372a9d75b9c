"""The operator's prompts: lines from the terminal and the console go through the same
answer(), each carrying who gave it, and what they did is recorded with who."""

from __future__ import annotations

import asyncio
import json
import socket

from idhil.runtime.realtime.operator import Operator


def test_the_first_line_given_starts_the_run_and_is_recorded_with_who_gave_it(tmp_path, run):
    log = tmp_path / "operator.jsonl"

    async def scenario():
        op = Operator(False, log)
        task = asyncio.create_task(op.confirm(3, 10))
        await asyncio.sleep(0)
        waiting = op.waiting
        op.submit("", "operator:anna@10.0.0.2 (console)")
        op.submit("", "operator@coordinator (terminal)")  # too late: waits for the next
        started = await task
        return waiting, started, op.waiting, [line.by for line in op.pending]

    waiting, started, after, left = run(scenario())
    assert waiting == "start" and started and after is None
    assert left == ["operator@coordinator (terminal)"]
    (event,) = [json.loads(x) for x in log.read_text().splitlines()]
    assert event["action"] == "start" and event["iteration"] == 3
    assert event["by"] == "operator:anna@10.0.0.2 (console)"


def test_an_abort_is_taken_by_the_run_and_other_lines_wait(run):
    async def scenario():
        op = Operator(False)
        op.submit("", "a@x")
        op.submit("a", "b@y")
        return op.abort_requested(), [line.text for line in op.pending], op.abort_requested()

    first, left, again = run(scenario())
    assert first is not None and first.by == "b@y"
    assert left == [""] and again is None


def test_in_auto_mode_runs_go_on_until_a_stop_is_given(tmp_path, run):
    async def scenario():
        op = Operator(True, tmp_path / "operator.jsonl")
        before = await op.confirm(0, 5)
        op.submit("q", "operator:ben@10.0.0.3 (console)")
        after = await op.confirm(1, 5)
        return before, after, op.who

    before, after, who = run(scenario())
    assert before and not after and who.startswith("operator:ben@")
    (event,) = [json.loads(x) for x in (tmp_path / "operator.jsonl").read_text().splitlines()]
    assert event["action"] == "stop" and event["by"] == who


def test_a_log_that_cannot_be_written_does_not_stop_the_campaign(tmp_path, run, caplog):
    op = Operator(False, tmp_path / "missing" / "operator.jsonl")
    op.record("estop", "x")
    assert "not recorded" in caplog.text


def test_end_of_input_stops_the_campaign_unless_the_console_drives_it(run):
    async def scenario(eof_stops: bool):
        op = Operator(False)
        op.eof_stops = eof_stops
        op._close()  # stdin ended (a coordinator started without a terminal)
        task = asyncio.create_task(op.confirm(0, 2))
        await asyncio.sleep(0.01)
        if not task.done():
            op.submit("", "operator:anna@10.0.0.2 (console)")
        return await task, op.who

    assert run(scenario(True)) == (False, "operator@" + socket.gethostname() + " (terminal)")
    assert run(scenario(False)) == (True, "operator:anna@10.0.0.2 (console)")
