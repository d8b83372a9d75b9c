"""The real-time coordinator: `idhil campaign CONFIG --realtime [--broker URL] [--auto]`.

It drives the same Campaign as lockstep (apply, measure, learn, persist) but each run happens
on the sites, each a process (or machine) of its own stepping on the wall clock:

1. wait until every site's retained status says it is there (a last will says "gone");
2. for each iteration: wait for the operator (a prompt on the terminal) unless --auto;
   estimate each site's clock offset (NTP-style pings over the control topic; a site that
   answers none is not armed: the campaign ends, naming it); publish each
   site's run package (its feedforward and emulated-network draws) and the arm command;
   sites whose config differs refuse and name the keys; the others ready their devices and
   report "armed"; once every site has (the readiness barrier, bounded by
   realtime.ready_timeout_s), pick the start instant realtime.start_delay_s ahead and send
   it (`start`), so no site's readying can overrun it; during
   the run, re-estimate the offsets every RESYNC_S and send them (`offsets`), so the sites'
   one-way delays follow a drifting clock, and once more after it (realtime.json records
   the drift and each link's one-way-delay error bound, clocks.clock_sync);
3. collect the sites' results (each site publishes its own on its record topic when done),
   assemble one RunRecord aligned by step index (`records.assemble`, as lockstep does), judge
   it (`records.verdict`) and hand it to the campaign. A site that vanishes (last will) or
   reports an abort aborts the run on every site; an aborted run is recorded and never
   learned from, and the next iteration waits until all sites are back.

During a run the coordinator keeps one line on stderr with the sites' progress
(`realtime.progress`: step, late and missed steps, link loss so far).

An emergency stop latches: the run under way is aborted and no run is armed until the
operator clears it (typing `clear` at the prompt, or `idhil estop --clear`) and every site
reports ready again.

One master: the coordinator holds a lease on its campaign, a retained claim on
`idhil/<campaign>/lease` with its session id, renewed every LEASE_RENEW_S; its last will
clears it, so it expires when the holder dies. A second coordinator finds the claim and
stops at once with one line naming the holder (CampaignError, exit 2); of two that claim at
the same moment, the earlier claim holds. Each coordinator connects with a client id of its
own session, so two never take each other's broker session.

Typing `a` + Enter during a run aborts that run; `q` stops the campaign.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import os
import secrets
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiomqtt

from idhil.bridges.backoff import Backoff
from idhil.runtime.broker import topics
from idhil.runtime.broker.client import diagnose, make_client
from idhil.runtime.broker.credentials import Credentials
from idhil.runtime.campaign.campaign import Campaign, CampaignError, Progress, write_json
from idhil.runtime.campaign.summary import IterationSummary
from idhil.runtime.clocks import clock_sync
from idhil.runtime.config.names import SITES
from idhil.runtime.config.schema import Config, RealtimeConfig, dumps
from idhil.runtime.links.envelope import DropCounter
from idhil.runtime.links.schedule import LinkSchedule
from idhil.runtime.realtime import messages, run_plan
from idhil.runtime.realtime.console.address import ConsoleAddress
from idhil.runtime.realtime.latch import Latch, clearing
from idhil.runtime.realtime.operator import Operator
from idhil.runtime.realtime.progress import ProgressLine
from idhil.runtime.records.assemble import assemble
from idhil.runtime.records.live_view import how_to_open
from idhil.runtime.records.provenance import START_REALTIME
from idhil.runtime.records.run_record import RunRecord
from idhil.runtime.records.site_result import SiteResult
from idhil.runtime.records.verdict import forgery_reason, record_verdict, verdict

log = logging.getLogger(__name__)

LIVE = ("ready", "done", "aborted", "armed", "running", "error", "estopped")
IDLE = ("ready", "done", "aborted")
SESSION_BACKOFF = Backoff(initial_s=0.2, factor=2.0, max_s=5.0)
RESYNC_S = 10.0  # clock offsets are re-estimated this often during a run
LEASE_RENEW_S = 2.0  # the claim is published again this often (it also repairs a lost one)
LEASE_SETTLE_S = 0.3  # after subscribing: the retained claim (and a rival's) has come by then
DISCONNECT_TIMEOUT_S = 5.0  # the broker acknowledges a DISCONNECT in milliseconds; a gone one never


@dataclass
class Coordinator:
    camp: Campaign
    broker: str
    operator: Operator
    status: dict[str, dict[str, Any]] = field(default_factory=dict)
    results: dict[tuple[str, int], SiteResult] = field(default_factory=dict)
    pongs: asyncio.Queue = field(default_factory=asyncio.Queue)
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    latch: Latch = field(default_factory=Latch)  # e-stop presses, latched until cleared
    session: str = field(default_factory=lambda: secrets.token_hex(6))
    lease: messages.Lease | None = None  # our claim, once made
    rival: messages.Lease | None = None  # a claim of another session that holds over ours
    refused: DropCounter = field(default_factory=DropCounter)
    last_error: str = ""  # why the broker connection failed last
    progress_line: ProgressLine = field(default_factory=ProgressLine)
    # What the console shows beyond the above: each site's newest clock offset and the run
    # under way (the iteration armed or running; None between runs).
    clock_offsets: dict[str, clock_sync.OffsetEstimate] = field(default_factory=dict)
    run_under_way: int | None = None
    start_at: dict[int, int] = field(default_factory=dict)  # run: its start instant, ns
    access: RealtimeConfig | None = None  # broker credentials, if not the config's own

    @property
    def name(self) -> str:
        return self.camp.cfg.campaign.name

    @property
    def _access(self) -> RealtimeConfig:
        return self.access or self.camp.cfg.realtime

    @property
    def estop(self) -> messages.Estop | None:
        """The latest e-stop press not yet cleared, or None."""
        return self.latch.latest

    async def main(self, iterations: int, progress: Callable[[Progress], None] | None) -> None:
        self.connected = asyncio.Event()
        self.connection_lost_at: float | None = None
        link = asyncio.create_task(self._connection())
        self.operator.on_line = self.changed.set  # an abort from the console is seen at once
        self.operator.start()
        try:
            await self._wait_connected(30.0)
            await self._claim()
            await self._wait_all(lambda s: s in LIVE, self.camp.cfg.realtime.ready_timeout_s,
                                 "sites to come up")
            self.camp.ensure_reference()
            total = iterations + 1
            while self.camp.next_index < total:
                m = self.camp.next_index
                self._check_lease()  # a rival whose claim holds over ours: we are not master
                if not await self._cleared():
                    break
                if not await self.operator.confirm(m, total):
                    self.operator.say("campaign stopped by the operator")
                    break
                if self.estop is not None:
                    continue  # an e-stop came while the prompt waited: clear it first
                self.run_under_way = m
                try:
                    summary = await self.iterate(m)
                finally:
                    self.run_under_way = None
                if progress is not None:
                    progress(Progress(summary, total))
        finally:
            self.camp.writer.flush()
            await self.release()
            await self._close_connection(link)

    async def _close_connection(self, link: asyncio.Task[None]) -> None:
        """End the broker session in order: the task leaves the client's context (MQTT
        DISCONNECT, socket closed by paho) before the event loop goes. A task cancelled and
        left to the loop's shutdown is cancelled again inside that context, and a write the
        client had scheduled then runs on a closed socket (asyncio logs a traceback of
        add_writer's EBADF)."""
        link.cancel()
        with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError, TimeoutError):
            await asyncio.wait_for(link, DISCONNECT_TIMEOUT_S)

    # -- the e-stop latch ------------------------------------------------------------------

    async def _cleared(self) -> bool:
        """Wait, if an e-stop is latched, until it is cleared; False: the operator stopped."""
        while self.estop is not None or self._sites_estopped():
            stop = self.estop
            detail = f"by {stop.principal}: {stop.reason}" if stop else "a site reports it"
            if self.operator.auto:
                self.operator.say(f"emergency stop latched ({detail}); waiting for "
                                  "`idhil estop --clear`")
                await self._wait_for(lambda: self.estop is None and not self._sites_estopped())
                continue
            if not await self.operator.clear_estop(detail):
                self.operator.say("campaign stopped by the operator")
                return False
            by = self.operator.who
            for topic, payload, retain in clearing(self.name, list(self.latch.presses.values()),
                                                   by):
                await self.publish(topic, payload, qos=1, retain=retain)
            await self._wait_for(lambda: self.estop is None and not self._sites_estopped(),
                                 timeout_s=10.0)
        return True

    def _sites_estopped(self) -> bool:
        return any(self.status.get(s, {}).get("state") == "estopped" for s in SITES)

    async def _wait_for(self, ok: Callable[[], bool], timeout_s: float | None = None) -> bool:
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while not ok():
            if end is not None and time.monotonic() > end:
                return False
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), 0.5)
        return True

    # -- the broker session ----------------------------------------------------------------

    async def _connection(self) -> None:
        """Keep a broker session: subscribe, read; on loss, reconnect with backoff (a run
        under way when the broker goes is aborted, see _await_run)."""
        waits = SESSION_BACKOFF.forever()
        while True:
            # Our own session's client id, and a will that gives the campaign up if we die.
            will = aiomqtt.Will(topics.lease(self.name), b"", qos=1, retain=True)
            client = make_client(self.broker, f"idhil-{self.name}-coordinator-{self.session}",
                                 self._access, will)
            try:
                async with client:
                    self.client = client
                    for t in ("status/+", "pong/+", "record/+", "estop/+", "clear", "lease"):
                        await client.subscribe(f"{topics.ROOT}/{self.name}/{t}", qos=1)
                    await client.subscribe(topics.progress(self.name, "+"), qos=0)
                    self.connected.set()
                    waits = SESSION_BACKOFF.forever()
                    await self._read(client)
            except aiomqtt.MqttError as exc:
                self.last_error = await diagnose(self.broker, self._access, exc)
                if self.connected.is_set():
                    log.warning("broker connection lost (%s); reconnecting", self.last_error)
                self.connected.clear()
                self.connection_lost_at = time.monotonic()
                self.status.clear()  # retained statuses come again after reconnecting
                self.changed.set()
                await asyncio.sleep(next(waits))

    async def _read(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            payload = message.payload if isinstance(message.payload, bytes) else b""
            try:
                self._on_message(message.topic, payload)
            except (messages.MessageError, KeyError, ValueError) as exc:
                # a malformed control-plane message is counted and ignored, never fatal
                reason = getattr(exc, "reason", type(exc).__name__)
                self.refused.drop(reason)
                log.warning("ignored a message on %s: %s", message.topic, exc)
            self.changed.set()

    def _on_message(self, topic: aiomqtt.Topic, payload: bytes) -> None:
        site = topic.value.rsplit("/", 1)[-1]
        c = self.name
        if topic.matches(topics.estop(c)):
            if not payload:
                return  # a cleared press's retained message removed (realtime.latch)
            stop = messages.estop(payload, site)
            self.latch.press(stop)
            log.warning("emergency stop by %s (%s): %s", site, stop.by, stop.reason)
        elif topic.matches(topics.clear(c)):
            clear = messages.clear(payload)
            self.latch.clear(clear)
            log.warning("emergency stop (press %s) cleared by %s", clear.press, clear.by)
        elif topic.matches(topics.lease(c)):
            self._on_lease(messages.lease(payload))
        elif topic.matches(topics.status(c, "+")) and site in SITES:
            self.status[site] = messages.status(payload)
        elif topic.matches(topics.progress(c, "+")) and site in SITES:
            self.progress_line.update(messages.progress(payload))
        elif topic.matches(topics.pong(c, "+")) and site in SITES:
            self.pongs.put_nowait((site, messages.pong(payload), time.time_ns()))
        elif topic.matches(topics.record(c, "+")) and site in SITES:
            result = SiteResult.from_arrays(run_plan.unpack(payload))
            if result.site != site:
                raise messages.MessageError("record", f"{site}'s topic carries {result.site}")
            self.results[(site, result.iteration)] = result

    # -- the lease: one coordinator per campaign --------------------------------------------

    def _on_lease(self, claim: messages.Lease | None) -> None:
        if claim is None or claim.session == self.session:
            return
        if self.lease is None or claim.wins_over(self.lease):
            self.rival = claim
        else:
            # A rival that lost: ours is put back at once (its claim overwrote it).
            self._renew_now.set()

    async def _claim(self) -> None:
        """Take the campaign's lease, or raise CampaignError naming who holds it."""
        self._renew_now = asyncio.Event()
        await asyncio.sleep(LEASE_SETTLE_S)  # a retained claim comes right after SUBACK
        self._check_lease()
        now = time.time_ns()
        self.lease = messages.Lease(self.session, socket.gethostname(), os.getpid(), now, now)
        await self._publish_lease()
        await asyncio.sleep(LEASE_SETTLE_S)  # a claim made at the same moment shows now
        self._check_lease()
        self._renewal = asyncio.create_task(self._renew())

    def _check_lease(self) -> None:
        if self.rival is not None:
            r = self.rival
            raise CampaignError(
                f"campaign {self.name} is held by {r.holder()}, since "
                f"{time.strftime('%H:%M:%S', time.localtime(r.since_ns / 1e9))}; "
                "stop that coordinator first")

    async def _publish_lease(self) -> None:
        assert self.lease is not None
        self.lease = dataclasses.replace(self.lease, renewed_ns=time.time_ns())
        await self.publish(topics.lease(self.name), json.dumps(dataclasses.asdict(self.lease)),
                           qos=1, retain=True)

    async def _renew(self) -> None:
        while True:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._renew_now.wait(), LEASE_RENEW_S)
            self._renew_now.clear()
            await self._publish_lease()

    async def release(self) -> None:
        """Give the lease up (a clean exit; a dead coordinator's last will does it)."""
        renewal = getattr(self, "_renewal", None)
        if renewal is not None:
            renewal.cancel()
        if self.lease is not None and self.rival is None and self.connected.is_set():
            with contextlib.suppress(aiomqtt.MqttError):
                await self.client.publish(topics.lease(self.name), b"", qos=1, retain=True)

    async def _wait_connected(self, timeout_s: float) -> None:
        try:
            await asyncio.wait_for(self.connected.wait(), timeout_s)
        except TimeoutError:
            why = self.last_error or "no answer"
            raise CampaignError(f"cannot reach the broker at {self.broker}: {why}") from None

    async def publish(self, topic: str, payload: bytes | str, qos: int = 0,
                      retain: bool = False) -> None:
        """Publish, waiting out a reconnect if the broker is away."""
        for _ in range(100):
            await self._wait_connected(60.0)
            try:
                await self.client.publish(topic, payload, qos=qos, retain=retain)
                return
            except aiomqtt.MqttError:
                await asyncio.sleep(0.2)
        raise CampaignError(f"cannot publish on {topic}: the broker keeps refusing")

    async def _wait_all(self, ok: Callable[[str], bool], timeout_s: float, what: str) -> None:
        def states() -> dict[str, str]:
            return {s: self.status.get(s, {}).get("state", "absent") for s in SITES}

        if not await self._wait_for(lambda: all(ok(v) for v in states().values()), timeout_s):
            raise CampaignError(f"timed out waiting for {what}: " + ", ".join(
                f"{s} {v}" for s, v in states().items()))

    async def offsets(self, pings: int = 16, patience: int = 8
                      ) -> dict[str, clock_sync.OffsetEstimate]:
        """Each answering site's clock offset (clocks.clock_sync); a site that leaves
        `patience` pings in a row unanswered (1 s each: gone, its link down, or busy) is left
        out."""
        while not self.pongs.empty():  # late answers to an earlier series
            self.pongs.get_nowait()
        out = {}
        for site in SITES:
            samples = []
            unanswered = 0
            for i in range(pings):
                if unanswered >= patience:
                    break
                t1 = time.time_ns()
                await self.publish(topics.control(self.name), json.dumps(
                    {"cmd": "ping", "site": site, "id": i, "t1": t1}))
                answer = await answer_to(self.pongs, site, i, 1.0)
                if answer is None:
                    unanswered += 1
                    continue
                unanswered = 0
                pong, t4 = answer
                samples.append(clock_sync.OffsetSample(pong.t1, pong.t2, pong.t3, t4))
            if samples:
                out[site] = clock_sync.estimate(samples)
        self.clock_offsets.update(out)
        return out

    # -- one iteration ---------------------------------------------------------------------

    async def iterate(self, m: int) -> IterationSummary:
        camp, cfg = self.camp, self.camp.cfg
        # What the last run left to write (its records, the verdict appended to the sites'
        # MCAP files: a copy of each, seconds of CPU for a long run) is done before this run
        # starts, so it takes no CPU from the sites' real-time steps.
        await asyncio.to_thread(camp.writer.flush)
        await self._wait_all(lambda s: s in IDLE, cfg.realtime.ready_timeout_s,
                             f"the sites to be ready for run {m}")
        offsets = await self.offsets()
        silent = [s for s in SITES if s not in offsets]
        if silent:
            # A site would take the start instant in its own clock as if it were ours: off
            # by its offset (on the multi-host bed, by up to 250 ms).
            raise CampaignError(
                f"run {m} not armed: {', '.join(silent)} answered none of the clock pings "
                "(its clock offset is unknown); is its process running and its link to the "
                "broker up?")
        schedules = await self._arm(m, offsets)
        armed_at = time.monotonic()
        t0 = time.perf_counter()
        history = [offsets]
        reason = await self._barrier(m, armed_at)
        if reason:
            await self._abort(m, reason)
        else:
            await self._start(m)
        resync = asyncio.create_task(self._resync(m, history))
        try:
            reason = await self._await_run(m, armed_at, reason)
        finally:
            resync.cancel()
        wall = time.perf_counter() - t0
        record = self._record(m, reason)
        summary = camp.finish(m, record, wall)
        if self.connected.is_set():  # a broker that did not come back: no pings either
            history.append(await self.offsets(patience=2))
        realtime = {
            "clock_offsets": {s: e.as_dict() for s, e in offsets.items()},
            "clock_sync": clock_sync.drift_summary(history),
            "one_way_delays": clock_sync.delay_error_bounds(
                history, {ln.name: (ln.sender, ln.receiver) for ln in camp.case.links}),
            "sites": {s: self.results[(s, m)].meta() for s in SITES if (s, m) in self.results},
            "refused_messages": self.refused.as_dict(),
            "schedules": {k: {"emulated_lost": int(v.lost.sum())} for k, v in schedules.items()},
        }
        # The sites whose records came by now (realtime.json lists the same): a record
        # that comes after the run was judged still closed its file first.
        self._verdict_to_records(m, record.reason)
        if camp.persist:
            camp.writer.submit(write_json, camp.iter_dir(m) / "realtime.json", realtime)
        for s in SITES:
            self.results.pop((s, m), None)
        return summary

    async def _resync(self, m: int, history: list[dict[str, clock_sync.OffsetEstimate]]
                      ) -> None:
        """Re-estimate the clock offsets every RESYNC_S during run m and send them to the
        sites, so the one-way delays they record follow a drifting clock (a lab PC without
        NTP drifts tens of ppm: 0.5 ms in 10 s at 50 ppm)."""
        while True:
            await asyncio.sleep(RESYNC_S)
            estimates = await self.offsets(patience=2)  # a silent site: not worth a wait
            history.append(estimates)
            await self.publish(topics.control(self.name), json.dumps(
                {"cmd": "offsets", "iteration": m,
                 "offsets_ns": {s: e.offset_ns for s, e in estimates.items()}}))

    async def _arm(self, m: int, offsets: dict[str, clock_sync.OffsetEstimate]
                   ) -> dict[str, LinkSchedule]:
        """Publish each site's run package, then the arm command with the start instant."""
        camp, cfg = self.camp, self.camp.cfg
        applied, schedules = camp.prepare(m)
        noise = camp.case.noise(m)
        receiver = {ln.name: ln.receiver for ln in camp.case.links}
        digests = {}
        for site in SITES:
            recv = {s: ff for s, ff in applied.items() if receiver[s.split(":")[0]] == site}
            send = {ln.name: (schedules[ln.name].delay_ms, schedules[ln.name].lost)
                    for ln in camp.case.links if ln.sender == site}
            nz = {k: v for k, v in noise.items() if k in send}
            pkg = run_plan.site_package(recv, send, nz)
            digests[site] = run_plan.digest(pkg)
            await self.publish(topics.package(self.name, site), pkg, qos=1)
        arm = run_plan.ArmCommand(self.name, m, {s: e.offset_ns for s, e in offsets.items()},
                                  dumps(cfg), digests)
        await self.publish(topics.control(self.name), arm.to_json(), qos=1)
        return schedules

    async def _barrier(self, m: int, armed_at: float) -> str:
        """Wait until every site reports run m armed (its device readied); returns why the
        run cannot start ("" once all are armed): a site's abort or e-stop, or the bound
        realtime.ready_timeout_s passing with sites still readying (named)."""
        bound = self.camp.cfg.realtime.ready_timeout_s
        end = time.monotonic() + bound

        def armed(s: str) -> bool:
            st = self.status.get(s, {})
            return st.get("state") == "armed" and st.get("iteration") == m

        while not all(armed(s) for s in SITES):
            reason = self._abort_reason(m, armed_at)
            if reason:
                return reason
            if time.monotonic() > end:
                slow = ", ".join(f"{s} {self.status.get(s, {}).get('state', 'absent')}"
                                 for s in SITES if not armed(s))
                return f"run {m} not started: devices not readied within {bound:g} s ({slow})"
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), 0.2)
        return ""

    async def _start(self, m: int) -> None:
        """Every site is armed: the start instant, realtime.start_delay_s from now (only the
        start command's delivery and the sites' clock offsets must fit in it)."""
        start_at = time.time_ns() + int(self.camp.cfg.realtime.start_delay_s * 1e9)
        self.start_at[m] = start_at
        await self.publish(topics.control(self.name), json.dumps(
            {"cmd": "start", "iteration": m, "start_at_ns": start_at}), qos=1)

    async def _await_run(self, m: int, armed_at: float, reason: str = "") -> str:
        """Wait for every site's result of run m; returns why the run was aborted, or ''.

        Declared rule: the run is aborted on every site if a site vanishes (last will),
        reports an abort or a trip, the operator or anyone raises an emergency stop, or the
        coordinator loses the broker during the run. Results of an aborted run are still
        collected for a while (they go in the archive), but nothing is learned from it.
        """
        cfg = self.camp.cfg
        duration = self.camp.case.steps * cfg.run.dt_s
        hard = time.monotonic() + cfg.realtime.start_delay_s + duration + 30.0
        self.progress_line.begin(m)
        try:
            return await self._collect(m, armed_at, hard, reason)
        finally:
            self.progress_line.end()

    async def _collect(self, m: int, armed_at: float, hard: float, reason: str = "") -> str:
        """`reason`: the run was aborted already (its abort sent)."""
        soft: float | None = time.monotonic() + 15.0 if reason else None
        while True:
            self.progress_line.show()
            if all((s, m) in self.results for s in SITES):
                return reason
            if not reason:
                reason = self._abort_reason(m, armed_at)
                if reason:
                    await self._abort(m, reason)
                    soft = time.monotonic() + 15.0
            now = time.monotonic()
            if soft is not None and now > soft:
                return reason
            gone = self._broker_gone_s()
            if reason and gone > self._broker_bound_s:
                # Nothing more can come: record the run (aborted) rather than wait on.
                return f"{reason}; the broker did not come back within {gone:.0f} s"
            if now > hard:
                return reason or "timed out waiting for the sites' records"
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), 0.2)

    def _abort_reason(self, m: int, armed_at: float) -> str:
        states = {s: self.status.get(s, {}) for s in SITES}
        refused = [s for s, st in states.items()
                   if st.get("state") == "refused" and st.get("iteration") == m]
        if refused:
            detail = "; ".join(f"{s}: {states[s].get('detail')}" for s in refused)
            raise CampaignError(f"sites refused to arm: {detail}")
        gone = [s for s, st in states.items() if st.get("state") == "gone"]
        if gone:
            return f"site {', '.join(gone)} vanished during the run (last will)"
        for s in SITES:  # a site that ended the run itself (trip, device fault, signal)
            res = self.results.get((s, m))
            if res is not None and res.aborted:
                return f"site {s} aborted: {res.reason}"
            st = states[s]
            if st.get("state") in ("aborted", "error", "estopped") and \
                    st.get("iteration", m) == m:
                return f"site {s} aborted: {st.get('detail')}"
        abort = self.operator.abort_requested()
        if abort is not None:
            self.operator.record("abort", abort.by, iteration=m)
            return f"aborted by the operator ({abort.by})"
        if self.estop is not None:
            return f"emergency stop by {self.estop.principal}: {self.estop.reason}"
        if self.connection_lost_at is not None and self.connection_lost_at > armed_at:
            return "the broker connection was lost during the run"
        return ""

    async def _abort(self, m: int, reason: str) -> None:
        """Tell every site to abort run m. With the broker away this waits for it at most
        realtime.ready_timeout_s: the run is recorded as aborted whether it comes back or
        not (the sites abort by themselves once their links go stale)."""
        try:
            await asyncio.wait_for(self.publish(topics.control(self.name), json.dumps(
                {"cmd": "abort", "iteration": m, "reason": reason}), qos=1), self._broker_bound_s)
        except (TimeoutError, CampaignError) as exc:
            log.warning("could not send the abort of run %d (%s): the broker is away",
                        m, exc or "timed out")

    @property
    def _broker_bound_s(self) -> float:
        """How long a run waits for a lost broker to come back, s (realtime.ready_timeout_s,
        the bound on waiting for the sites)."""
        return self.camp.cfg.realtime.ready_timeout_s

    def _broker_gone_s(self) -> float:
        """How long the broker connection has been down, s (0 while connected)."""
        if self.connected.is_set() or self.connection_lost_at is None:
            return 0.0
        return time.monotonic() - self.connection_lost_at

    def _verdict_to_records(self, m: int, reason: str) -> None:
        """Append run m's verdict to each site's MCAP file that this machine holds and the
        site has closed (its record came, sent after the file was closed); a site on another
        host keeps its own file, which then ends with the site's own events only."""
        camp = self.camp
        if not camp.persist:
            return
        for s in SITES:
            path = camp.iter_dir(m) / f"{s}.mcap"
            if (s, m) in self.results and path.is_file():
                camp.writer.submit(record_verdict, path, s, m, reason)
            else:
                log.debug("run %d: no closed %s here to append the verdict to", m, path)

    def _record(self, m: int, reason: str) -> RunRecord:
        """One RunRecord of run m from the sites' results, judged by the declared rules."""
        case, cfg = self.camp.case_for(m), self.camp.cfg  # run m's sites derive its signals
        got = {s: self.results.get((s, m)) for s in SITES}
        rec = assemble(case.sites, case.links, got, m, cfg.run.seed, cfg.run.stale_steps)
        if not reason:
            reason = next((f"site {s} aborted: {r.reason}" for s, r in got.items()
                           if r is not None and r.aborted), "")
        if not reason:  # forged or conflicting samples were refused: nothing learned from it
            reason = forgery_reason({s: r.drops for s, r in got.items() if r is not None})
        if not reason and any(r is None for r in got.values()):
            reason = "no record from " + ", ".join(s for s, r in got.items() if r is None)
        missed = {s: r.missed for s, r in got.items() if r is not None}
        late = {s: float(r.clock.get("max_us", 0.0)) / 1e6 for s, r in got.items()
                if r is not None}
        reason = verdict(rec, self.camp.verdict_rules(), reason, missed, late)
        rec.aborted, rec.reason = bool(reason), reason
        rec.meta["summary"] = {"realtime": True, "missed_steps": missed,
                               "late_max_s": late,
                               "start_ns": self.start_at.get(m, 0), "start_clock": START_REALTIME}
        return rec


async def run_realtime(camp: Campaign, broker: str | None, auto: bool, iterations: int,
                       progress: Callable[[Progress], None] | None,
                       live_port: int | None = None,
                       console: ConsoleAddress | None = None) -> None:
    """Run a real-time campaign; without a broker, start a private one, authenticated with
    credentials made for the campaign (broker.credentials, in <campaign>/.broker), and the
    three sites (with live views on live_port, live_port + 1, ... if given); with `console`,
    serve the operator console there while it runs."""
    from idhil.runtime.broker import credentials
    from idhil.runtime.broker.mosquitto import Broker, free_port
    from idhil.runtime.realtime.site_launcher import SiteLauncher

    operator = Operator(auto, camp.root / "operator.jsonl" if camp.persist else None)

    async def coordinate(url: str, access: RealtimeConfig | None = None) -> None:
        coord = Coordinator(camp, url, operator, access=access)
        if console is None:
            await coord.main(iterations, progress)
            return
        from idhil.runtime.realtime.console.app import serve_coordinator

        operator.eof_stops = False  # no terminal: the page drives it
        async with serve_coordinator(coord, iterations + 1, console) as page:
            operator.say(f"operator console: {page}")
            await coord.main(iterations, progress)

    if broker:
        await coordinate(broker)
        return
    port = free_port()
    url = f"mqtt://127.0.0.1:{port}"
    creds = credentials.make(camp.root / ".broker", camp.cfg.campaign.name, url)
    with Broker(port=port, auth=creds) as b:
        cfg_file = camp.root / "campaign.toml"
        configs = {site: _with_access(camp.cfg, creds, site, camp.root / ".broker")
                   for site in SITES}
        with SiteLauncher(cfg_file, b.url, camp.root.parent, live_port=live_port,
                          configs=configs) as sites:
            for site, live in sites.live_urls(camp.cfg.realtime.live_host).items():
                operator.say(f"live view of {site}: {how_to_open(live)}")
            operator.say(f"e-stop: idhil estop {creds.folder / 'estop.toml'}")
            access = dataclasses.replace(camp.cfg.realtime, username="operator",
                                         password_file=str(creds.password_files["operator"]))
            await coordinate(b.url, access)


def _with_access(cfg: Config, creds: Credentials, site: str, folder: Path
                 ) -> Path:
    """The campaign's config with `site`'s credentials on the private broker, as a file."""
    rt = dataclasses.replace(cfg.realtime, username=site,
                             password_file=str(creds.password_files[site]))
    path = folder / f"{site}.toml"
    path.write_text(dumps(dataclasses.replace(cfg, realtime=rt)), encoding="utf-8")
    path.chmod(0o600)
    return path


async def answer_to(pongs: asyncio.Queue, site: str, ping_id: int, timeout_s: float
                    ) -> tuple[messages.Pong, int] | None:
    """From the queue of (site, pong, arrival ns): the answer of `site` to ping `ping_id` and
    when it came, or None after timeout_s. Answers to earlier pings that come late are
    dropped: taken for this one, each ping of the series would read its predecessor's answer
    and none would count."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            got, pong, t4 = await asyncio.wait_for(pongs.get(), left)
        except TimeoutError:
            return None
        if got == site and pong.id == ping_id:
            return pong, t4
    return None
