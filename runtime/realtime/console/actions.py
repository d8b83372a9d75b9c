"""An action from the console, carried out as the terminal or `idhil estop` would: start,
abort and stop go to the Operator as the lines a terminal would give (`Enter`, `a`, `q`), so
one prompt takes whichever comes first; a clear answers the clear prompt when the campaign
waits at it, else it goes onto the clear topic as `idhil estop --clear` sends it (with --auto,
or an e-stop that came while the start prompt waited); an e-stop is published on the
operator's own e-stop topic through the coordinator's broker session. Everything the page
does is thus done with the operator's MQTT identity and nothing more.

Every request that reaches here is recorded in the campaign's operator log, done or refused,
with who asked.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from idhil.runtime.broker import topics
from idhil.runtime.realtime.console import rules
from idhil.runtime.realtime.latch import clearing

if TYPE_CHECKING:
    from idhil.runtime.realtime.coordinator import Coordinator

log = logging.getLogger(__name__)

LINES = {"start": "", "abort": "a", "stop": "q"}
MAX_REASON = 300


@dataclass(frozen=True)
class Outcome:
    status: int  # HTTP: 200 done, 409 not now, 503 no broker session
    message: str


async def perform(coord: Coordinator, action: str, body: dict[str, Any], by: str) -> Outcome:
    """Carry out `action` for `by` if the rules allow it now; the body is already checked to
    be a JSON object with a string action."""
    op = coord.operator
    why = rules.refusal(coord, action)
    if why:
        op.record("refused", by, request=action, why=why)
        status = 409 if rules.connected(coord) else 503
        return Outcome(status, why)
    if action in LINES:
        op.submit(LINES[action], by)
        if action == "start":
            return Outcome(200, f"run {coord.camp.next_index} starts")
        if action == "abort":
            return Outcome(200, f"run {coord.run_under_way} is being aborted")
        when = " after the run under way" if coord.run_under_way is not None else ""
        return Outcome(200, f"the campaign stops{when}")
    if action == "estop":
        reason = body.get("reason", "")
        if not isinstance(reason, str):
            return Outcome(400, "'reason' must be a string")
        reason = reason.strip()[:MAX_REASON] or "from the console"
        principal = coord.camp.cfg.realtime.username or "operator"
        # Retained with its own id, as `idhil estop` presses (realtime.latch): a site that
        # reconnects comes back latched, and a clear names this press.
        await coord.publish(topics.estop(coord.name, principal), json.dumps(
            {"by": by, "reason": reason, "t_ns": time.time_ns(), "id": os.urandom(8).hex()}),
            qos=1, retain=True)
        op.record("estop", by, reason=reason)
        log.warning("emergency stop from the console by %s: %s", by, reason)
        return Outcome(200, "emergency stop sent")
    # clear: the request names the latch it clears (the page shows its cause first)
    held = rules.latch(coord)
    assert held is not None  # rules.refusal said one is latched
    ack = body.get("ack")
    if not isinstance(ack, str) or not ack:
        return Outcome(400, "a clear must acknowledge the latched e-stop's cause ('ack': "
                            "its id, as the page shows it)")
    if ack != held.id:
        op.record("refused", by, request="clear", why="acknowledged another e-stop")
        return Outcome(409, f"the cause acknowledged is not the one latched now (by "
                            f"{held.principal}: {held.reason}); read it again")
    if op.waiting == "clear":
        op.submit("clear", by)  # the prompt publishes it, as for a typed clear
    else:
        for topic, payload, retain in clearing(coord.name, list(coord.latch.presses.values()),
                                               by):
            await coord.publish(topic, payload, qos=1, retain=retain)
        op.record("clear", by, cause=f"by {held.principal}: {held.reason}")
    return Outcome(200, "emergency stop cleared")
