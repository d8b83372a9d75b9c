"""The guard's decisions of one iteration, folded into one line.

Each learner's guard reports its own decision (`ilc.learner`: "<signal> iteration <m>: <why>;
back to the best trajectory, gain x<g>"), and one system error sends every learned signal
back at once: a campaign of four signals printed four near-identical lines per iteration.
Decisions with the same reason are said once, with the signals (and their new gains) they
apply to; a decision of another shape is kept as it is.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

_DECISION = re.compile(r"^(?P<signal>\S+) (?P<label>[^:]+): (?P<why>.+); back to the best "
                       r"trajectory, gain x(?P<gain>\S+)$")


def fold(events: Iterable[str]) -> list[str]:
    """One line per distinct reason, in the order first seen; [] when there were none."""
    by_why: dict[str, list[tuple[str, str]]] = {}
    other: list[str] = []
    for event in events:
        m = _DECISION.match(event)
        if m is None:
            other.append(event)
            continue
        by_why.setdefault(m["why"], []).append((m["signal"], m["gain"]))
    lines = []
    for why, decisions in by_why.items():
        gains = {g for _, g in decisions}
        names = ", ".join(s for s, _ in decisions)
        if len(gains) == 1:
            lines.append(f"{why}: {names} back to the best trajectory, gain x{gains.pop()}")
        else:
            each = ", ".join(f"{s} x{g}" for s, g in decisions)
            lines.append(f"{why}: back to the best trajectory, gains {each}")
    return lines + other
