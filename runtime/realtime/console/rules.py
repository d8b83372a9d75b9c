"""Which action the campaign takes now, and why not: the same rules as the terminal's prompts
and `idhil estop`, read from the coordinator (so the page's buttons and the API agree).

    start   the campaign waits at its start prompt, every site is ready, no e-stop latched,
            no start already on its way (a second operator pressing start is refused)
    abort   a run is under way
    stop    the campaign goes on (the stop is taken at the next prompt, as a typed `q`)
    estop   always, while the coordinator has its broker session (the operator's identity)
    clear   an e-stop is latched and no run is still ending; the request names the latch it
            clears (at the clear prompt it answers the prompt, else it is sent as
            `idhil estop --clear` sends it)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from idhil.runtime.config.names import SITES

if TYPE_CHECKING:
    from idhil.runtime.realtime.coordinator import Coordinator

ACTIONS = ("start", "abort", "stop", "estop", "clear")
IDLE = ("ready", "done", "aborted")


@dataclass(frozen=True)
class Latch:
    """A latched emergency stop as the console names it: `id` is what a clear acknowledges."""

    id: str
    principal: str
    by: str
    reason: str
    sites: tuple[str, ...]  # the sites reporting it latched

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "principal": self.principal, "by": self.by,
                "reason": self.reason, "sites": list(self.sites)}


def latch(coord: Coordinator) -> Latch | None:
    """The e-stop latched now (the coordinator's, or one only the sites report), or None."""
    sites = tuple(s for s in SITES if coord.status.get(s, {}).get("state") == "estopped")
    stop = coord.estop
    if stop is not None:
        return Latch(stop.press, stop.principal, stop.by, stop.reason,
                     sites)
    if not sites:
        return None
    told = coord.status[sites[0]].get("estop")
    told = told if isinstance(told, dict) else {}
    principal, by = str(told.get("principal", "?")), str(told.get("by", "?"))
    reason = str(told.get("reason", "a site reports it"))
    return Latch(f"{principal}:{by}:{reason}"[:300], principal, by, reason, sites)


def connected(coord: Coordinator) -> bool:
    event = getattr(coord, "connected", None)  # made when the coordinator's main starts
    return event is not None and event.is_set()


def refusal(coord: Coordinator, action: str) -> str:
    """Why `action` cannot be taken now; "" when it can."""
    op = coord.operator
    if action not in ACTIONS:
        return f"unknown action '{action[:40]}' (one of {', '.join(ACTIONS)})"
    if not connected(coord):
        return "the coordinator has no broker session right now: use the e-stop button " \
            "or `idhil estop`"
    held = latch(coord)
    queued = {line.text for line in op.pending}
    if action == "start":
        if held is not None:
            return f"an emergency stop is latched (by {held.principal}: {held.reason}): " \
                "clear it first"
        if op.auto:
            return "runs start by themselves in this campaign (--auto)"
        if "" in queued:
            return "a start is already on its way"
        if coord.run_under_way is not None:
            return f"run {coord.run_under_way} is under way"
        if op.waiting != "start":
            return "the campaign is not waiting for a start"
        busy = {s: coord.status.get(s, {}).get("state", "absent") for s in SITES}
        busy = {s: v for s, v in busy.items() if v not in IDLE}
        if busy:
            return "not every site is ready: " + ", ".join(f"{s} {v}" for s, v in busy.items())
        return ""
    if action == "abort":
        if coord.run_under_way is None:
            return "no run is under way"
        if any(t.startswith("a") for t in queued):
            return "an abort is already on its way"
        return ""
    if action == "stop":
        return "a stop is already on its way" if "q" in queued else ""
    if action == "clear":
        if held is None:
            return "no emergency stop is latched"
        if "clear" in queued:
            return "a clear is already on its way"
        if coord.run_under_way is not None:
            return f"run {coord.run_under_way} is still ending: clear the e-stop once it has"
        return ""
    return ""  # estop


def allowed(coord: Coordinator) -> dict[str, str]:
    """Per action, why not ("" = it can be taken now): what the page's buttons show."""
    return {a: refusal(coord, a) for a in ACTIONS}
