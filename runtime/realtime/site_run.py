"""One site, one run, on the wall clock: the same step function and coupling as in lockstep.

At each tick k the site reads its device (a rig site), takes its inputs from its
`SiteCoupling` (what its receivers hold plus the feedforward), steps, sends its coupling
outputs through the emulated network with step tag k, and hands its set points to the
device through the safety supervisor. Everything is kept per step for the run's
`SiteResult`, and streamed into the site's MCAP file as it happens.

A run ends early when it is aborted (coordinator, signal, a trip, an e-stop): the others are
told first (`announce`), then the device goes to its safe state. An e-stop is honoured
whenever it comes, before the first step too.

Time, not steps, judges what is old (DESIGN.md, safety invariants): the age of a held
coupling sample is the time since its step began on the run's common timeline (step 0 at
the agreed instant, one step per dt), read from the monotonic clock when it is used, so a
site that runs overdue steps back to back (the clock's catch-up) sees the ages the samples
really have. A partner from which nothing fresh has arrived for `abort_stale_s` (wall time
since the last sample taken, or since step 0 if none came) ends the run at once
(`partner_lost`), and the others are told: the run would step on what that lab's rig did
seconds ago. Silence is judged by arrivals, not by the held sample's age, so partners that
all run late together (a loaded host) are not taken for lost while their samples still come.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

import numpy as np

from idhil.runtime.records.site_result import SiteResult
from idhil.runtime.rig.adapter import DeviceAdapter
from idhil.runtime.sites.coupling import SiteCoupling
from idhil.runtime.sites.protocol import RigSite, StepFailed

log = logging.getLogger(__name__)

# How long telling the others may hold up the device's safe state: a site cut off from the
# network (its cable pulled) cannot get the broker's acknowledgement until the link is back,
# and its device must not wait for that. The message still goes out when the link returns.
ANNOUNCE_WAIT_S = 0.25

Announce = Callable[[str, bool], Awaitable[None]]  # (why the run ended, raise an e-stop)


class SiteRun:
    """Steps one site for one run; `abort` and `estop` may be called at any time."""

    def __init__(
        self,
        coupling: SiteCoupling,
        iteration: int,
        recorder: Any = None,
        adapter: DeviceAdapter | None = None,
        announce: Announce | None = None,
        abort_stale_s: float = math.inf,
    ) -> None:
        self.site = coupling.site
        self.coupling = coupling
        self.iteration = iteration
        self.recorder = recorder
        self.adapter = adapter
        self.announce = announce
        self.abort_stale_s = abort_stale_s
        self.k = -1  # the step under way (-1: none yet)
        self._origin_ns = 0  # step 0's deadline, time.monotonic_ns() scale
        self._dt_ns = int(round(coupling.site.dt * 1e9))
        self.abort_reason = ""
        self.abort_t_ns = 0
        self.events: list[dict[str, Any]] = []
        site = self.site
        self._setpoints = ([site.output_names.index(n) for n in site.setpoints]
                           if isinstance(site, RigSite) else [])

    def abort(self, reason: str) -> None:
        if not self.abort_reason:
            self.abort_reason = reason
            self.abort_t_ns = time.time_ns()

    def estop(self, reason: str) -> None:
        """Emergency stop from outside: trip the device's supervisor (if any), end the run.
        Everyone heard it already, so it is not raised again."""
        if self.adapter is not None:
            self.adapter.supervisor.trip(self.k, f"emergency stop: {reason}", kind="estop",
                                         latch=False)
        self.abort(f"emergency stop: {reason}")

    async def run(
        self, ticks: AsyncIterator[int], clock_stats: Callable[[], dict[str, Any]],
        start_ns: int = 0,
    ) -> SiteResult:
        """Step on `ticks`; step k's deadline is start_ns + k dt on the clock the coupling's
        scheduler runs on (the emulated network releases step k's samples at that deadline
        plus their delay)."""
        site = self.site
        n = site.steps
        outputs = np.full((n, len(site.output_names)), math.nan)
        inputs = np.full((n, len(site.input_names)), math.nan)
        stepped = np.zeros(n, dtype=bool)
        state = site.initial_state()
        dt_ns = self._dt_ns
        self._origin_ns = start_ns
        async for k in ticks:
            self.k = k
            if not self._origin_ns:  # no agreed instant: the timeline starts at this tick
                self._origin_ns = time.monotonic_ns() - k * dt_ns
            if self.abort_reason:
                break
            reading = self._read_device(k)
            if self.abort_reason:
                break
            x = self.coupling.inputs(k, reading)
            lost = self.partner_lost(time.monotonic_ns())
            if lost:
                self.abort(lost)
                break
            try:
                state, out = site.step(state, k, x)
            except StepFailed as exc:  # the model cannot go on (an FMU's doStep failed)
                self.abort(str(exc))
                break
            outputs[k], inputs[k], stepped[k] = out, x, True
            now = time.time_ns()
            sent = self.coupling.send(k, out, now, start_ns + k * dt_ns)
            if not self._command_device(k, out):
                break
            if self.recorder is not None:
                self.recorder.step(k, now, out, self.coupling.received_now, sent)
        return await self._finish(outputs, inputs, stepped, clock_stats)

    def _read_device(self, k: int) -> tuple[float, ...]:
        """The device's last readback, checked by the supervisor (which may trip)."""
        adapter = self.adapter
        if adapter is None:
            return ()
        reading, fresh = adapter.reading()
        sup = adapter.supervisor
        if adapter.error:
            sup.trip(k, f"device error: {adapter.error}")
        sup.readback(k, reading if fresh else None, time.monotonic_ns())
        if sup.tripped:
            self.abort(f"trip: {sup.tripped}")
        return reading

    def _command_device(self, k: int, out: tuple[float, ...]) -> bool:
        """Send the step's set points through the supervisor; False if it tripped."""
        adapter = self.adapter
        if adapter is None:
            return True
        wanted = tuple(out[i] for i in self._setpoints)
        primary = self.coupling.links_in[0].name if self.coupling.links_in else ""
        age_s = self.age_s(primary, time.monotonic_ns()) if primary else 0.0
        command = adapter.supervisor.command(k, wanted, age_s)
        if adapter.supervisor.tripped:
            self.abort(f"trip: {adapter.supervisor.tripped}")
            return False  # straight to the safe state, within this step
        adapter.send(k, command)
        return True

    def age_s(self, link: str, now_ns: int) -> float:
        """How old the sample `link`'s receiver holds is at `now_ns` (monotonic), s: the time
        since its step began on the run's timeline; before the first sample, since step -1
        (a link that delivers nothing ages from the start, as in the records)."""
        step = self.coupling.receivers[link].step
        return max(now_ns - self._origin_ns - step * self._dt_ns, 0) / 1e9

    def partner_lost(self, now_ns: int, wall_ns: int | None = None) -> str:
        """Why the run must end because a partner went silent (nothing fresh arrived from it
        for abort_stale_s), or "". `now_ns`: monotonic; `wall_ns`: the arrivals' clock
        (time.time_ns(), as the data planes stamp them)."""
        wall = time.time_ns() if wall_ns is None else wall_ns
        for ln in self.coupling.links_in:
            rx = self.coupling.receivers[ln.name]
            silent = ((wall - rx.taken_ns) / 1e9 if rx.taken_ns
                      else (now_ns - self._origin_ns) / 1e9)
            if silent > self.abort_stale_s:
                what = "nothing arrived" if not rx.taken_ns else "nothing fresh"
                return (f"partner lost: link {ln.name}: {what} from {ln.sender} for "
                        f"{silent:.2f} s (run.abort_stale_s {self.abort_stale_s:g} s)")
        return ""

    async def _finish(
        self, outputs: np.ndarray, inputs: np.ndarray, stepped: np.ndarray,
        clock_stats: Callable[[], dict[str, Any]],
    ) -> SiteResult:
        """Tell the others, make the device safe, close the coupling, record the events."""
        if self.abort_reason and self.announce is not None:
            latch = self.adapter is not None and self.adapter.supervisor.latching
            try:
                await asyncio.wait_for(self.announce(self.abort_reason, latch),
                                       ANNOUNCE_WAIT_S)
                self.events.append({"kind": "announced", "k": self.k, "t_ns": time.time_ns(),
                                    "cause": ("e-stop raised: " if latch else "abort told: ")
                                    + self.abort_reason})
            except TimeoutError:
                log.warning("the broker did not take the abort within %.2f s (link down?): "
                            "the device is made safe first, the message follows",
                            ANNOUNCE_WAIT_S)
            except Exception as exc:  # telling the others must not keep the device energized
                log.warning("could not announce the abort: %s", exc)
        await self.make_safe()
        await self.coupling.plane.drain(0.5)
        coupling = self.coupling.close()
        if self.abort_reason:
            self.events.append({"kind": "abort", "cause": self.abort_reason, "k": self.k,
                                "t_ns": self.abort_t_ns})
        if self.recorder is not None:
            for ev in self.events:
                fields = {key: v for key, v in ev.items() if key not in ("kind", "cause", "t_ns")}
                self.recorder.event(ev["t_ns"], ev["kind"], ev["cause"], **fields)
        site = self.site
        return SiteResult(
            site.name, self.iteration, tuple(site.input_names), tuple(site.output_names),
            inputs, outputs, stepped, coupling, bool(self.abort_reason), self.abort_reason,
            clock_stats(), self.coupling.drops.as_dict(), self.events,
        )

    async def make_safe(self) -> None:
        """The device to its safe state (never raises); its supervisor's events recorded."""
        adapter = self.adapter
        if adapter is None:
            return
        started = time.time_ns()
        report = await adapter.safe_state()
        for ev in adapter.supervisor.events:
            self.events.append({"kind": ev.kind, "cause": ev.cause, "k": ev.k, "t_ns": ev.t_ns})
        self.events.append({"kind": "safe_state", "cause": report, "k": self.k,
                            "t_ns": time.time_ns(), "started_ns": started})
        self.adapter = None  # made safe once; a later call has nothing to do
