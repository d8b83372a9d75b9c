"""What one iteration of a campaign measured, as one type, and the two forms it is written in.

`IterationSummary` is what `Campaign.finish` returns, the live table shows and `report.html`
plots. It is written in two forms, each pinned here and nowhere else:

- `to_dict()` / `from_dict()`: everything, as `iter-NNN/summary.json` and the `iterations`
  of `state.json` hold it (a campaign folder written before this type existed reads back:
  the keys are the same);
- `to_json()`: the public subset that `--json` prints per iteration (DESIGN.md, "Command
  line contract"): index, E, E_ratio, E_ratio_internet, floor_ratio, signals, reference_rms,
  aborted, and the reason of an aborted run.

Units: E and the ratios are dimensionless; a signal's norm is its unit times sqrt(steps), its
rms and `reference_rms` are in the signal's unit (W for powers, kph, %, g as named); wall_s
and simulated_s in s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True, slots=True)
class SignalError:
    """A coupling signal's error e = c_sender - c_receiver over one run (eq. 1)."""

    norm: float  # ||e||_2
    rms: float

    def to_dict(self) -> dict[str, float]:
        return {"norm": self.norm, "rms": self.rms}


@dataclass(frozen=True, slots=True)
class IterationSummary:
    index: int
    aborted: bool
    reason: str
    signals: dict[str, SignalError]
    reference_rms: dict[str, float]  # RMS deviation from the zero-delay run, by key
    wall_s: float
    simulated_s: float
    links: dict[str, dict[str, Any]]  # each link's statistics (links.stats)
    E: float | None = None  # eq. 2; None for an aborted run
    E_ratio: float | None = None  # E / E^0
    E_ratio_internet: float | None = None  # over the Internet links' signals
    floor_ratio: float | None = None  # this run's estimate of the E/E^0 no law goes below
    excluded: list[str] | None = None  # signals without a baseline error (not in E)
    rig: dict[str, Any] = field(default_factory=dict)  # the run's rig conditions
    convergence: dict[str, dict[str, Any]] = field(default_factory=dict)  # per learned signal
    guard_events: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)  # the run record's own (realtime...)

    def _measured(self) -> dict[str, Any]:
        """What both forms carry of what the run measured."""
        return {
            "E": self.E,
            "E_ratio": self.E_ratio,
            "E_ratio_internet": self.E_ratio_internet,
            "floor_ratio": self.floor_ratio,
            "signals": {k: v.to_dict() for k, v in self.signals.items()},
            "reference_rms": dict(self.reference_rms),
        }

    def to_json(self) -> dict[str, Any]:
        """The iteration as `--json` prints it (the command line's contract)."""
        out = {"index": self.index, **self._measured(), "aborted": self.aborted}
        if self.reason:
            out["reason"] = self.reason
        return out

    def to_dict(self) -> dict[str, Any]:
        """Everything, as summary.json and state.json hold it."""
        out = {"index": self.index, "aborted": self.aborted, "reason": self.reason,
               **self._measured(), "wall_s": self.wall_s, "simulated_s": self.simulated_s,
               "links": dict(self.links)}
        if self.excluded is not None:
            out["excluded"] = list(self.excluded)
        out.update(self.extra)
        out["rig"] = dict(self.rig)
        out["convergence"] = dict(self.convergence)
        out["guard_events"] = list(self.guard_events)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> IterationSummary:
        """Back from to_dict's form; KeyError, TypeError or ValueError if it is not one."""
        if not isinstance(d, dict):
            raise TypeError(f"an iteration summary is a table, not {type(d).__name__}")
        rest = {k: v for k, v in d.items() if k not in _KEYS}
        return cls(
            index=int(d["index"]),
            aborted=bool(d["aborted"]),
            reason=str(d.get("reason") or ""),
            signals={k: SignalError(float(v["norm"]), float(v["rms"]))
                     for k, v in d["signals"].items()},
            reference_rms={k: float(v) for k, v in d["reference_rms"].items()},
            wall_s=float(d["wall_s"]),
            simulated_s=float(d["simulated_s"]),
            links=dict(d.get("links", {})),
            E=_number(d.get("E")),
            E_ratio=_number(d.get("E_ratio")),
            E_ratio_internet=_number(d.get("E_ratio_internet")),
            floor_ratio=_number(d.get("floor_ratio")),
            excluded=list(d["excluded"]) if "excluded" in d else None,
            rig=dict(d.get("rig", {})),
            convergence=dict(d.get("convergence", {})),
            guard_events=list(d.get("guard_events", [])),
            extra=rest,
        )


_KEYS = {"index", "aborted", "reason", "E", "E_ratio", "E_ratio_internet", "floor_ratio",
         "signals", "reference_rms", "wall_s", "simulated_s", "links", "excluded", "rig",
         "convergence", "guard_events"}


def _number(x: Any) -> float | None:
    return None if x is None else float(x)
