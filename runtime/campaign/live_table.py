"""The live table a campaign prints on stderr: one row per iteration, and a progress bar."""

from __future__ import annotations

import sys
from typing import Any, TextIO

from idhil.runtime.campaign.campaign import Progress
from idhil.runtime.campaign.guard_lines import fold


class LiveTable:
    """Rows of iteration, E/E^0, per-signal error RMS, reference deviation, wall time."""

    def __init__(self, signals: tuple[str, ...], stream: TextIO | None = None) -> None:
        self.signals = signals
        self.out = stream or sys.stderr
        self.tty = self.out.isatty()
        self.wall = 0.0
        head = ["iter", "E/E0"] + [f"{s} kW" for s in signals] + ["P_batt dev kW", "wall s"]
        self.widths = [max(len(h), 8) for h in head]
        self._line(head)

    def _line(self, cells: list[str]) -> None:
        self.out.write("  ".join(c.rjust(w) for c, w in zip(cells, self.widths)) + "\n")

    def __call__(self, p: Progress) -> None:
        s: dict[str, Any] = p.summary
        self.wall += s["wall_s"]
        if self.tty:
            self.out.write("\r\033[K")
        if s["aborted"]:
            cells = [str(s["index"]), "aborted"] + [""] * len(self.signals) + ["", ""]
            self._line(cells)
            self.out.write(f"  run {s['index']} aborted: {s['reason']}\n")
        else:
            cells = [str(s["index"]), f"{s['E_ratio']:.4f}"]
            cells += [f"{s['signals'][k]['rms'] / 1e3:.3f}" for k in self.signals]
            cells += [f"{s['reference_rms'].get('P_batt', float('nan')) / 1e3:.3f}"]
            cells += [f"{self.wall:.1f}"]
            self._line(cells)
        for line in fold(s.get("guard_events", ())):
            self.out.write(f"  guard: {line}\n")
        for chk in s.get("convergence", {}).values():
            if not chk["monotonic"]:
                self.out.write(f"  warning: {chk['message']}\n")
        done = s["index"] + 1
        if self.tty and done < p.total:
            filled = int(30 * done / p.total)
            self.out.write(f"[{'#' * filled}{'.' * (30 - filled)}] {done}/{p.total} runs")
        self.out.flush()
