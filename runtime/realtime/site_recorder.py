"""What a real-time site writes into its MCAP file during a run (records.mcap), and into its
live view when it has one (records.live_view): the same messages, written once.

Per step: the receiver instance of every coupling signal it receives (held, u, value, age,
stale), the sender instance of every one it sends, all its own signals and the clock (the
step's lateness, late and missed steps so far); per arriving sample: its one-way delay and
whether it was used; at the end: link statistics and the clock's statistics over the run; any
time: events (warnings, aborts, clamps, trips) as foxglove.Log.

The live view carries every `live_every`-th step (events, samples of those steps and the
end-of-run figures always): a watcher needs tens of updates a second, not the file's every
step. The recorder also keeps what the site's progress message reports (`progress`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from idhil.runtime.clocks.wall_clock import FixedStepClock
from idhil.runtime.links.envelope import Envelope
from idhil.runtime.links.stats import link_stats
from idhil.runtime.realtime.run_plan import ArmCommand
from idhil.runtime.records import mcap as mr
from idhil.runtime.records.mcap import LiveSink
from idhil.runtime.records.provenance import idhil_version
from idhil.runtime.records.site_result import SiteResult
from idhil.runtime.sites.case_study import CaseStudy
from idhil.runtime.sites.coupling import ReceivedSample, SentSample
from idhil.runtime.sites.protocol import Site


class SiteRecorder:
    def __init__(
        self, path: Path, site: Site, case: CaseStudy, arm: ArmCommand,
        clock: FixedStepClock | None = None, live: LiveSink | None = None, live_every: int = 1,
        start_at_ns: int = 0,
    ) -> None:
        self.site = site
        self.dt = site.dt
        self.clock = clock
        self.live_every = max(1, live_every)
        self.rec = mr.McapRecorder(
            path,
            metadata={"site": site.name, "campaign": arm.campaign,
                      "iteration": str(arm.iteration), "dt_s": repr(site.dt),
                      "steps": str(site.steps), "start_at_ns": str(start_at_ns),
                      "idhil_version": idhil_version()},
            events=mr.events_channel(site.name), source=site.name, live=live,
            # The config the coordinator armed the run with (this site ran it with its own
            # [sites] and [realtime] sections: the deployment, not the run's parameters).
            attachments={"campaign.toml": ("application/toml", arm.config_toml.encode())},
        )
        self.links_in = [ln for ln in case.links if ln.receiver == site.name]
        self.links_out = [ln for ln in case.links if ln.sender == site.name]
        self.ch_recv = {ln.name: self.rec.add_channel(mr.coupling_received_channel(
            site.name, ln.name)) for ln in self.links_in}
        self.ch_sent = {ln.name: self.rec.add_channel(mr.coupling_sent_channel(
            site.name, ln.name)) for ln in self.links_out}
        self.ch_sample = {ln.name: self.rec.add_channel(mr.link_sample_channel(
            site.name, ln.name)) for ln in self.links_in}
        self.ch_stats = {ln.name: self.rec.add_channel(mr.link_stats_channel(
            site.name, ln.name)) for ln in self.links_in}
        self.ch_signals = self.rec.add_channel(mr.signals_channel(site.name, site.output_names))
        self.ch_clock = self.rec.add_channel(mr.clock_channel(site.name))
        self.ch_clock_stats = self.rec.add_channel(mr.clock_stats_channel(site.name))
        self.names = site.output_names
        self.stale_steps = case.cfg.run.stale_steps
        self.stale_at_end: dict[str, bool] = {}
        # What has arrived on each inbound link so far (taken or reordered) and the newest
        # sequence number among it: the progress message's loss so far.
        self.arrived = {ln.name: 0 for ln in self.links_in}
        self.newest_seq = {ln.name: -1 for ln in self.links_in}
        self.k = -1

    def __enter__(self) -> SiteRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.rec.__exit__(*exc)  # type: ignore[arg-type]

    def step(
        self,
        k: int,
        now_ns: int,
        outputs: tuple[float, ...],
        received: list[ReceivedSample],
        sent: list[SentSample],
    ) -> None:
        self.k = k
        t = k * self.dt
        live = k % self.live_every == 0
        w = self.rec.write
        for r in received:
            self.stale_at_end[r.signal] = r.stale
            w(self.ch_recv[r.signal], now_ns, {
                "k": k, "t": t, "held": r.held, "correction": r.correction,
                "receiver": r.held + r.correction, "age": r.age, "stale": r.stale}, live=live)
        for s in sent:
            w(self.ch_sent[s.signal], now_ns, {"k": k, "t": t, "sender": s.value, "seq": s.seq},
              live=live)
        w(self.ch_signals, now_ns, {"k": k, "t": t, "values": dict(zip(self.names, outputs))},
          live=live)
        clock = self.clock
        if clock is not None:
            w(self.ch_clock, now_ns, {
                "k": k, "t": t, "lateness_us": clock.last_lateness_ns / 1e3,
                "late_steps": clock.late_steps, "missed": clock.missed,
                "step_us": (time.monotonic_ns() - clock.last_tick_ns) / 1e3,
            }, live=live)

    def sample(self, sig: str, env: Envelope, delay_ms: float, verdict: str) -> None:
        """An arriving sample (sites.coupling's hook): taken, reordered or refused."""
        msg = {"k": self.k, "seq": env.seq, "k_sent": env.step, "delay_ms": delay_ms,
               "accepted": verdict == ""}
        if verdict in ("", "reordered"):
            self.arrived[sig] += 1
            self.newest_seq[sig] = max(self.newest_seq[sig], env.seq)
        else:
            msg["refused"] = verdict
        self.rec.write(self.ch_sample[sig], time.time_ns(), msg,
                       live=self.k % self.live_every == 0)

    def event(self, t_ns: int, kind: str, cause: str, **fields: Any) -> None:
        self.rec.event(t_ns, kind, cause, **fields)

    def progress(self) -> dict[str, Any]:
        """The run so far, for the site's progress message: step, clock, and per inbound link
        the samples arrived and those lost so far (sequence numbers below the newest arrived
        that never came)."""
        clock = self.clock
        return {
            "k": self.k, "steps": self.site.steps,
            "late_steps": clock.late_steps if clock is not None else 0,
            "missed": clock.missed if clock is not None else 0,
            "links": {sig: {"received": n, "lost": max(0, self.newest_seq[sig] + 1 - n)}
                      for sig, n in self.arrived.items()},
        }

    def finish(self, result: SiteResult) -> None:
        """The run's link statistics and clock figures, then close the file."""
        now = time.time_ns()
        k = max(self.k, 0)
        t = k * self.dt
        c = result.coupling
        ran = int(result.stepped.sum())
        for sig in self.ch_stats:
            st = link_stats(ran, c.held_step[sig], c.arrivals[sig], self.dt,
                            self.stale_steps, c.rejected.get(sig, 0))
            msg = {"k": k, "t": t, "received": st.received, "lost": st.lost,
                   "reordered": st.reordered, "malformed": st.rejected,
                   "stale": bool(self.stale_at_end.get(sig, False)),
                   "stale_steps": st.stale_steps, "delay_ms_p50": st.delay_p50_ms,
                   "delay_ms_p99": st.delay_p99_ms, "delay_ms_max": st.delay_max_ms,
                   "gap_ms_max": st.gap_max_s * 1e3}
            self.rec.write(self.ch_stats[sig], now, msg)
        stats = {key: v for key, v in result.clock.items()
                 if key in mr.clock_stats_channel("").schema["properties"]}
        self.rec.write(self.ch_clock_stats, now, {"k": k, "t": t, **stats})
        self.rec.close()
