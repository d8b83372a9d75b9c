"""Where a record came from: the idhil version that wrote it, and what a run's recorded start
instant (`start_ns` in its summary) is, said in words.

A real-time run's step 0 begins at the instant the coordinator armed the sites with (its wall
clock, `time.time_ns()`; each site starts on it after its own clock offset). A lockstep run has
no such instant: what is recorded is the wall time it began stepping, and its simulated time
runs faster than the wall clock from there. Exports carry the phrase with the instant, so a
file aligned by absolute time says which of the two it was aligned on.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

START_REALTIME = "real-time start: the instant step 0 began, on the coordinator's wall clock"
START_LOCKSTEP = ("lockstep wall start: when the lockstep run began stepping (simulated time "
                  "runs faster than the wall clock from there)")
START_REFERENCE = ("run 0's start: the zero-delay reference is run 0's sites without the "
                   "network, simulated, and is aligned with run 0")


def idhil_version() -> str:
    """The installed idhil distribution's version ("(not installed)" from a bare checkout)."""
    try:
        return version("idhil")
    except PackageNotFoundError:
        return "(not installed)"
