"""The e-stop latch: the presses not yet cleared, and what clearing one publishes.

A press lives on the broker as the retained message on `estop/<principal>` (topics), so a site
that starts or reconnects while one is latched comes back latched. Each press carries an id;
a clear names the press it answers, and one that names a press not latched here is refused
(and counted by the caller). Clearing a press removes its retained message (an empty
retained payload on its topic) and then says so on the clear topic; the latch is released
when no press is left. Only the operator and the e-stop button may write either (the ACL of
`secure init` and of the private sim-only broker, broker.acl).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from idhil.runtime.broker import topics
from idhil.runtime.realtime.messages import Clear, Estop, MessageError


@dataclass
class Latch:
    presses: dict[str, Estop] = field(default_factory=dict)  # press id -> the press

    def press(self, stop: Estop) -> bool:
        """Latch `stop`; True if nothing was latched before."""
        first = not self.presses
        self.presses[stop.press] = stop
        return first

    def clear(self, clear: Clear) -> bool:
        """Release the press `clear` names; True once no press is left. MessageError("press")
        for a clear that names none latched here."""
        if clear.press not in self.presses:
            raise MessageError("press", f"clears press '{clear.press}', which is not latched")
        del self.presses[clear.press]
        return not self.presses

    @property
    def latest(self) -> Estop | None:
        return max(self.presses.values(), key=lambda s: s.t_ns, default=None)

    def __bool__(self) -> bool:
        return bool(self.presses)


def clearing(campaign: str, presses: list[Estop], by: str) -> list[tuple[str, str, bool]]:
    """(topic, payload, retain) to publish, in order, to clear `presses`: each press's retained
    message removed, then the clear naming it."""
    out: list[tuple[str, str, bool]] = []
    for stop in presses:
        out.append((topics.estop(campaign, stop.principal), "", True))
        out.append((topics.clear(campaign), json.dumps({"by": by, "press": stop.press}), False))
    return out
