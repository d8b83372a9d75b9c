"""Dynamometer / test-bed controller driver: the AK supervisory channel (remote/manual,
standby, start/stop, state, error list; TCP or serial, at most 10 Hz) and the fast loop on
CAN at the step rate (speed set point and engine torque demand out, speed and torque back;
bridges/dbc/dyno.dbc).

Limits (`DynoLimits`): the speed set point is clamped to [min, max] and its change per step
to +-max_speed_step_rad_s, the torque demand to [min, max]; each clamp is reported
(`reading.clamps`, `dyno.clamps`). A set point that is not a finite number is refused with
LimitError and nothing is sent.

Faults: an error in a fast-loop step (timeout, corrupted feedback, wrong DLC or counter, a
device no longer running or no longer in remote, a dropped link) latches a fault: the
driver goes to its safe state (torque demand zero, speed ramped to idle within the step
limit, then SPAU and STBY over AK), then re-raises. Until `reset_fault()` every step raises
DriverFaulted. Supervisory calls (AK) latch the same way: a refused, garbled or unanswered
telegram leaves the test bed in a state the driver no longer knows.

Watchdog: with `ak_watchdog_s`, taking remote control also sets the controller's AK
watchdog (the `watchdog` code, verified with `read_watchdog`), so that the test bed drops
to standby on its own when this host falls silent; while in remote the driver then keeps
the AK channel alive, reading the state every quarter of that time. A keep-alive that
fails, or a state that is no longer remote, latches a fault at the next step.

    cfg = DynoConfig("tcp://127.0.0.1:7000", "can://socketcand/127.0.0.1:29536/can0")
    async with Dyno(cfg) as d:
        await d.remote()
        await d.start()
        r = await d.step(1500 * RPM, 300.0)   # every 10 ms
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import TypeVar

from idhil.bridges.backoff import Backoff
from idhil.bridges.codecs.ak_codes import AkCodes
from idhil.bridges.devices.ak_client import AkClient, AkLinkConfig, number
from idhil.bridges.devices.can_exchange import CanExchange
from idhil.bridges.devices.limits import Clamp, ClampLog, check_range, clamp, quantize_within
from idhil.bridges.devices.safe_state import SafeReport
from idhil.bridges.errors import (
    BridgeError,
    DeviceRefused,
    DriverFaulted,
    FrameError,
    LimitError,
    LinkTimeout,
)

T = TypeVar("T")
RPM = math.pi / 30.0  # rad/s per rpm: the device speaks rpm, the driver SI
FEEDBACK_STATES = {0: "Standby", 1: "Idle", 2: "Run", 3: "Starting", 7: "Fault"}


@dataclass(frozen=True, slots=True)
class DynoLimits:
    min_speed_rad_s: float = 0.0
    max_speed_rad_s: float = 3000.0 * RPM
    min_torque_nm: float = 0.0
    max_torque_nm: float = 880.0
    max_speed_step_rad_s: float = 3.0  # per step (300 rad/s^2 at 10 ms)
    idle_speed_rad_s: float = 750.0 * RPM

    def __post_init__(self) -> None:
        check_range("DynoLimits", "speed", self.min_speed_rad_s, self.max_speed_rad_s)
        check_range("DynoLimits", "torque", self.min_torque_nm, self.max_torque_nm)
        if not self.max_speed_step_rad_s > 0:
            raise LimitError("DynoLimits", "max_speed_step_rad_s must be positive")
        if not self.min_speed_rad_s <= self.idle_speed_rad_s <= self.max_speed_rad_s:
            raise LimitError("DynoLimits", "idle speed outside the speed range")


@dataclass(frozen=True, slots=True)
class DynoConfig:
    ak_url: str  # tcp://... or serial://...
    can_url: str  # can://socketcand/..., can://socketcan/..., can://virtual/...
    limits: DynoLimits = field(default_factory=DynoLimits)
    codes: AkCodes = field(default_factory=AkCodes)
    ak_channel: int = 0
    ak_max_rate_hz: float = 10.0
    ak_timeout_s: float = 0.3
    can_timeout_s: float = 0.02  # one step's exchange
    step_s: float = 0.01  # pace of the safe-state speed ramp
    start_timeout_s: float = 3.0
    safe_ramp_timeout_s: float = 2.0
    connect_timeout_s: float = 3.0
    backoff: Backoff = field(default_factory=Backoff)
    safe_on_fault: bool = True
    ak_watchdog_s: float | None = None  # set when taking remote control; None: as it is


@dataclass(frozen=True, slots=True)
class DynoStatus:
    remote: bool
    state: str  # STBY, SPAU, SSTA (the AK words)
    busy: bool
    error_status: int


@dataclass(frozen=True, slots=True)
class DynoReading:
    t_s: float  # time.monotonic() when the feedback arrived
    speed_rad_s: float
    torque_nm: float
    state: str  # Standby, Idle, Run, Starting, Fault
    remote: bool
    device_limited: bool  # the device clamped a set point (its limits are tighter)
    device_fault: bool  # the device's error list is not empty
    error_status: int
    speed_set_rad_s: float  # as sent
    torque_demand_nm: float  # as sent
    clamps: tuple[Clamp, ...]
    rtt_s: float


class Dyno:
    def __init__(self, config: DynoConfig) -> None:
        self.config = config
        self.where = f"dyno {config.ak_url} + {config.can_url}"
        self.ak = AkClient(AkLinkConfig(
            config.ak_url, config.ak_channel, config.ak_max_rate_hz, config.ak_timeout_s,
            connect_timeout_s=config.connect_timeout_s, backoff=config.backoff,
        ))
        self.can = CanExchange(config.can_url, "dyno", "DynoCommand", "DynoFeedback",
                               config.connect_timeout_s)
        cmd = self.can.command.message
        self._speed_res_rpm = float(cmd.get_signal_by_name("SpeedSetpoint").scale)
        self._torque_res_nm = float(cmd.get_signal_by_name("TorqueDemand").scale)
        self.clamps = ClampLog()
        self.last: DynoReading | None = None
        self.fault: BridgeError | None = None
        self.last_safe: SafeReport | None = None
        self._speed_ref: float | None = None  # last speed set point sent (rad/s)
        self._torque_ref = 0.0
        self.watchdog_s: float | None = None  # the AK watchdog as the device read it back
        self.keepalives = 0
        self._keepalive: asyncio.Task[None] | None = None
        self._keepalive_error: BridgeError | None = None
        self.holds_remote = False  # this driver took remote control and has not given it back

    # -- lifetime ----------------------------------------------------------------------
    async def connect(self) -> None:
        await self.ak.connect()
        await self.can.connect()

    async def close(self, safe: bool = True) -> None:
        """Safe state first (unless told otherwise, or already faulted); then, if this
        driver took remote control, hand the test bed back to manual (SMAN), as its panel
        expects of a host that is done with it; then close both links. Never raises for the
        hand-back."""
        if safe and self.fault is None:
            await self.safe_state()
        await self._stop_keepalive()
        if self.holds_remote:
            with contextlib.suppress(BridgeError, TimeoutError):
                async with asyncio.timeout(2 * self.config.ak_timeout_s):
                    await self._s("manual")
                self.holds_remote = False
        await self.can.close()
        await self.ak.close()

    async def __aenter__(self) -> Dyno:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def reset_fault(self) -> None:
        self.fault = None

    # -- supervisory (AK) --------------------------------------------------------------
    def _check_fault(self) -> None:
        if self.fault is not None:
            raise DriverFaulted(self.where, f"latched fault ({self.fault}); call reset_fault()")

    async def _on_fault(self, exc: BridgeError) -> None:
        if self.config.safe_on_fault:
            self.fault = exc
            await self.safe_state()

    async def _guarded(self, fn: Callable[..., Awaitable[T]], *args: object) -> T:
        """Run one supervisory operation; an error in it latches a fault and goes safe."""
        self._check_fault()
        try:
            return await fn(*args)
        except BridgeError as exc:
            await self._on_fault(exc)
            raise

    async def _s(self, name: str) -> None:
        await self.ak.request(getattr(self.config.codes, name))

    async def remote(self) -> None:
        """Take remote control (SREM; refused OF while another host holds it) and, with
        `ak_watchdog_s`, set the AK watchdog, verify it and keep the channel alive."""
        await self._guarded(self._remote)

    async def _remote(self) -> None:
        await self._s("remote")
        self.holds_remote = True
        want = self.config.ak_watchdog_s
        if want is None:
            return
        codes = self.config.codes
        await self.ak.request(codes.watchdog, f"{want:g}")
        got = number(self.ak.url, await self.ak.request(codes.read_watchdog))
        if abs(got - want) > 1e-6 * max(1.0, want):
            raise DeviceRefused(self.ak.url, f"AK watchdog set to {want:g} s reads back "
                                f"{got:g} s")
        self.watchdog_s = got
        await self._stop_keepalive()
        if got > 0:
            self._keepalive_error = None
            self._keepalive = asyncio.create_task(self._keep_alive(got / 4))

    async def _keep_alive(self, period_s: float) -> None:
        """Read the state every `period_s` while in remote: the AK watchdog hears from us."""
        while True:
            await asyncio.sleep(period_s)
            try:
                st = await self._status()
            except BridgeError as exc:
                self._keepalive_error = exc
                return
            self.keepalives += 1
            if not st.remote:
                self._keepalive_error = DeviceRefused(
                    self.ak.url, f"dyno left remote mode (state {st.state}): the front panel "
                    "or another host took control")
                return

    async def _stop_keepalive(self) -> None:
        task, self._keepalive = self._keepalive, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def manual(self) -> None:
        await self._stop_keepalive()
        await self._guarded(self._s, "manual")
        self.holds_remote = False

    async def standby(self) -> None:
        await self._guarded(self._s, "standby")

    async def pause(self) -> None:
        await self._guarded(self._s, "pause")

    async def stop(self) -> None:
        await self._guarded(self._s, "stop")

    async def reset(self) -> None:
        """Clear the device's error list (SRES)."""
        await self._guarded(self._s, "reset")

    async def start(self, wait: bool = True) -> DynoStatus:
        """Start (SSTA); with `wait`, poll the state until it runs and is no longer busy."""
        return await self._guarded(self._start, wait)

    async def _start(self, wait: bool) -> DynoStatus:
        await self._s("start")
        deadline = time.monotonic() + self.config.start_timeout_s
        while True:
            st = await self._status()
            if not wait or (st.state == "SSTA" and not st.busy):
                break
            if time.monotonic() > deadline:
                raise LinkTimeout(self.ak.url, f"dyno not running {self.config.start_timeout_s} "
                                  f"s after start (state {st.state}{' busy' if st.busy else ''})")
        speed_set, torque = await self._setpoints()
        self._speed_ref, self._torque_ref = speed_set, torque
        return st

    async def status(self) -> DynoStatus:
        return await self._guarded(self._status)

    async def _status(self) -> DynoStatus:
        r = await self.ak.request(self.config.codes.state)
        if len(r.data) < 2 or r.data[0] not in ("SREM", "SMAN"):
            raise FrameError(self.ak.url, f"unexpected state reply {' '.join(r.data)!r}")
        return DynoStatus(r.data[0] == "SREM", r.data[1], "BUSY" in r.data[2:], r.error_status)

    async def errors(self) -> tuple[int, ...]:
        """The device's error list (ASTF)."""
        return await self._guarded(self._errors)

    async def _errors(self) -> tuple[int, ...]:
        r = await self.ak.request(self.config.codes.errors)
        n = int(number(self.ak.url, r, 0))
        return tuple(int(number(self.ak.url, r, i + 1)) for i in range(n))

    async def version(self) -> str:
        return await self._guarded(self._version)

    async def _version(self) -> str:
        r = await self.ak.request(self.config.codes.version)
        return " ".join(r.data)

    async def measured(self) -> tuple[float, float]:
        """(speed rad/s, torque N m) over AK (slow; the fast loop is `step`)."""
        return await self._guarded(self._measured)

    async def _measured(self) -> tuple[float, float]:
        rs = await self.ak.request(self.config.codes.read_speed)
        rt = await self.ak.request(self.config.codes.read_torque)
        return number(self.ak.url, rs) * RPM, number(self.ak.url, rt)

    async def setpoints(self) -> tuple[float, float]:
        """(speed set point rad/s, torque demand N m) the device holds, over AK."""
        return await self._guarded(self._setpoints)

    async def _setpoints(self) -> tuple[float, float]:
        r = await self.ak.request(self.config.codes.read_setpoints)
        return number(self.ak.url, r, 0) * RPM, number(self.ak.url, r, 1)

    # -- fast loop (CAN) ---------------------------------------------------------------
    def _limit(self, speed: float, torque: float) -> tuple[float, float, tuple[Clamp, ...]]:
        lim = self.config.limits
        w, c_speed = clamp(self.where, "speed_rad_s", speed, lim.min_speed_rad_s,
                           lim.max_speed_rad_s)
        t, c_torque = clamp(self.where, "torque_nm", torque, lim.min_torque_nm,
                            lim.max_torque_nm)
        ref = self._speed_ref if self._speed_ref is not None else lim.idle_speed_rad_s
        step = lim.max_speed_step_rad_s
        w2, c_step = clamp(self.where, "speed_change_rad_s", w, ref - step, ref + step)
        if c_step is not None:
            c_step = Clamp("speed_change_rad_s", speed, w2)
        clamps = tuple(c for c in (c_speed, c_step, c_torque) if c is not None)
        # onto the frame's grid without leaving the range or the step window
        w_lo = max(lim.min_speed_rad_s, ref - step) / RPM
        w_hi = min(lim.max_speed_rad_s, ref + step) / RPM
        w3 = quantize_within(w2 / RPM, w_lo, w_hi, self._speed_res_rpm) * RPM
        t3 = quantize_within(t, lim.min_torque_nm, lim.max_torque_nm, self._torque_res_nm)
        return w3, t3, clamps

    async def step(self, speed_set_rad_s: float, torque_demand_nm: float) -> DynoReading:
        """One fast-loop step: set points out (clamped), feedback back."""
        self._check_fault()
        w, t, clamps = self._limit(speed_set_rad_s, torque_demand_nm)
        for c in clamps:
            self.clamps.add(c)
        try:
            if self._keepalive_error is not None:
                exc, self._keepalive_error = self._keepalive_error, None
                raise exc
            reading = await self._exchange(w, t, True, clamps, self.config.can_timeout_s)
            if reading.state != "Run" or not reading.remote:
                raise DeviceRefused(self.config.can_url, f"dyno not accepting set points "
                                    f"(state {reading.state}, "
                                    f"{'remote' if reading.remote else 'manual'})")
        except BridgeError as exc:
            await self._on_fault(exc)
            raise
        return reading

    async def _exchange(self, w: float, t: float, enable: bool, clamps: tuple[Clamp, ...],
                        timeout_s: float) -> DynoReading:
        t0 = time.monotonic()
        fb = await self.can.exchange(
            {"SpeedSetpoint": w / RPM, "TorqueDemand": t, "Enable": int(enable)}, timeout_s
        )
        self._speed_ref, self._torque_ref = w, t
        t1 = time.monotonic()
        self.last = DynoReading(
            t1, fb["SpeedMeasured"] * RPM, fb["TorqueMeasured"],
            FEEDBACK_STATES.get(int(fb["State"]), f"?{int(fb['State'])}"),
            fb["Remote"] >= 0.5, fb["LimitActive"] >= 0.5, fb["Fault"] >= 0.5,
            int(fb["ErrorStatus"]), w, t, clamps, t1 - t0,
        )
        return self.last

    # -- safe state --------------------------------------------------------------------
    async def safe_state(self) -> SafeReport:
        """Torque demand zero, speed ramped to idle (within the per-step limit, at the step
        pace), then SPAU and STBY over AK; confirmed when AK reports STBY. Never raises."""
        report = SafeReport(self.where)
        cfg = self.config
        if self._speed_ref is not None:
            try:
                async with asyncio.timeout(cfg.safe_ramp_timeout_s):
                    await self._ramp_to_idle(report)
            except (BridgeError, TimeoutError) as exc:
                report.errors.append(str(exc) or f"{cfg.can_url}: idle ramp timed out")
        self._speed_ref = None
        for name in ("pause", "standby"):
            try:
                async with asyncio.timeout(4 * cfg.ak_timeout_s + 1.0):
                    await self._s(name)
                report.steps.append(getattr(cfg.codes, name))
            except (BridgeError, TimeoutError) as exc:
                report.errors.append(str(exc) or f"{cfg.ak_url}: {name} timed out")
        try:
            async with asyncio.timeout(4 * cfg.ak_timeout_s + 1.0):
                st = await self._status()
            report.confirmed = st.state == "STBY"
            if not report.confirmed:
                report.errors.append(f"{cfg.ak_url}: state {st.state} after STBY")
        except (BridgeError, TimeoutError) as exc:
            report.errors.append(str(exc) or f"{cfg.ak_url}: state read timed out")
        self.last_safe = report
        return report

    async def _ramp_to_idle(self, report: SafeReport) -> None:
        lim, cfg = self.config.limits, self.config
        assert self._speed_ref is not None
        w = self._speed_ref
        await self._exchange(w, 0.0, True, (), cfg.can_timeout_s)
        report.steps.append("torque demand 0")
        next_t = time.monotonic()
        idle = lim.idle_speed_rad_s
        while abs(w - idle) > self._speed_res_rpm * RPM:
            step = lim.max_speed_step_rad_s
            target = max(w - step, min(w + step, idle))
            lo, hi = min(w, target) / RPM, max(w, target) / RPM
            w = quantize_within(target / RPM, lo, hi, self._speed_res_rpm) * RPM
            next_t += cfg.step_s
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            await self._exchange(w, 0.0, True, (), cfg.can_timeout_s)
        report.steps.append("speed at idle")
