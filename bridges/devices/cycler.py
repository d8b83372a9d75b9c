"""Battery cycler driver: a current (or power) set point and a voltage/current readback per
step (10 ms), output on/off, remote mode, over SCPI (tcp://, serial://) or CAN (can://).

Limits: every set point is clamped to `CyclerLimits` (by default the cycler's 0-60 V,
+-200 A, +-12 kW) before it is sent, and each clamp is reported (`reading.clamps`,
`cycler.clamps`); a set point that is not a finite number is refused with LimitError and
nothing is sent. A readback voltage outside [v_min, v_max] is a ProtectionTrip.

Faults: any error in an exchange (timeout, garbled or truncated reply, refusal, a dropped
link, a protection trip) latches a fault: the driver goes to its safe state (set point
zero, output off, confirmed by readback where the device still answers: the output reads
off and |I| lies within the current reading's accuracy band, `current_accuracy_fs` of full
scale, since a reading at 0 A still carries its noise), then re-raises
the error. Until `reset_fault()` every call raises DriverFaulted. Current is positive on
discharge.

    async with Cycler(CyclerConfig("tcp://127.0.0.1:5025")) as cy:
        await cy.remote()
        await cy.output(True)
        r = await cy.set_current(12.5)      # every 10 ms
        r.voltage_v, r.current_a
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field

from idhil.bridges.backoff import Backoff
from idhil.bridges.devices.cycler_can_link import CanCyclerLink
from idhil.bridges.devices.cycler_link import (
    CyclerCommand,
    CyclerLink,
    CyclerMeasurement,
    CyclerMode,
)
from idhil.bridges.devices.cycler_scpi_link import ScpiCyclerLink
from idhil.bridges.devices.limits import Clamp, ClampLog, check_range, clamp
from idhil.bridges.devices.safe_state import SafeReport
from idhil.bridges.errors import BridgeError, DeviceRefused, DriverFaulted, ProtectionTrip
from idhil.bridges.url import parse_url

log = logging.getLogger(__name__)

# A cycler acquires voltage and current once per period (10 ms); a reading taken right as
# the output opens may be the acquisition before it, so a second look waits two periods.
ACQUISITION_WAIT_S = 0.02


@dataclass(frozen=True, slots=True)
class CyclerLimits:
    v_min: float = 0.0
    v_max: float = 60.0
    i_min: float = -200.0
    i_max: float = 200.0
    p_min: float = -12000.0
    p_max: float = 12000.0

    def __post_init__(self) -> None:
        check_range("CyclerLimits", "voltage", self.v_min, self.v_max, contains_zero=False)
        check_range("CyclerLimits", "current", self.i_min, self.i_max)
        check_range("CyclerLimits", "power", self.p_min, self.p_max)


@dataclass(frozen=True, slots=True)
class CyclerConfig:
    url: str
    limits: CyclerLimits = field(default_factory=CyclerLimits)
    timeout_s: float = 0.02  # one step's exchange
    supervisory_timeout_s: float = 0.5  # identify, remote, safe state (each request)
    connect_timeout_s: float = 2.0
    backoff: Backoff = field(default_factory=Backoff)
    safe_on_fault: bool = True
    watchdog_s: float | None = None  # armed when taking remote control; None: as it is
    # [-] accuracy of a current reading as a share of full scale (the larger of |i_min|,
    # |i_max|): cyclers state +-0.05-0.1 % FS; a reading within it counts as 0 A.
    current_accuracy_fs: float = 0.001

    @property
    def zero_band_a(self) -> float:
        """|I| within this reads as 0 A (A): the accuracy band at full scale."""
        return self.current_accuracy_fs * max(abs(self.limits.i_min), abs(self.limits.i_max))


@dataclass(frozen=True, slots=True)
class CyclerReading:
    t_s: float  # time.monotonic() when the readback arrived
    voltage_v: float
    current_a: float
    output_on: bool
    mode: CyclerMode
    setpoint: float  # as sent (after clamping), A or W
    clamps: tuple[Clamp, ...]
    device_limited: bool
    rtt_s: float

    @property
    def power_w(self) -> float:
        return self.voltage_v * self.current_a


def make_link(config: CyclerConfig) -> CyclerLink:
    if parse_url(config.url).scheme == "can":
        return CanCyclerLink(config.url, config.connect_timeout_s)
    return ScpiCyclerLink(config.url, config.backoff, config.connect_timeout_s)


class Cycler:
    def __init__(self, config: CyclerConfig, link: CyclerLink | None = None) -> None:
        self.config = config
        self.where = config.url
        self.link = link or make_link(config)
        self.clamps = ClampLog()
        self.command = CyclerCommand(CyclerMode.CURRENT, 0.0, False)
        self.last: CyclerReading | None = None
        self.fault: BridgeError | None = None
        self.last_safe: SafeReport | None = None
        self.exchanges = 0
        self.watchdog_s: float | None = None  # as the device read it back
        self.holds_remote = False  # this driver took remote control and has not given it back

    async def connect(self) -> None:
        await self.link.connect()

    async def close(self, safe: bool = True) -> None:
        """Safe state first (unless told otherwise, or already faulted); then, if this
        driver took remote control, hand it back (local mode, which releases the interface
        lock); then close the link. A LAN instrument releases its lock when the client hangs
        up, but a serial line or a CAN bus never hangs up: without the hand-back the next
        client, on any interface, is refused (-203). Never raises for the hand-back."""
        if safe and self.fault is None:
            if self.holds_remote:
                await self.local()
            else:
                await self.safe_state()
        if self.holds_remote:
            await self._hand_back()
        await self.link.close()

    async def __aenter__(self) -> Cycler:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _check_fault(self) -> None:
        if self.fault is not None:
            raise DriverFaulted(self.where, f"latched fault ({self.fault}); call reset_fault()")

    def reset_fault(self) -> None:
        self.fault = None

    async def identify(self) -> str | None:
        """The instrument's identity (*IDN? over SCPI; None over CAN, which has none)."""
        self._check_fault()
        try:
            return await self.link.identify(self.config.supervisory_timeout_s)
        except BridgeError as exc:
            await self._on_fault(exc)
            raise

    async def remote(self) -> CyclerReading:
        """Take remote control (refused while another client holds it) and arm the device's
        watchdog with `config.watchdog_s`, verified by read-back; returns a readback at the
        current command (zero, off)."""
        self._check_fault()
        timeout = self.config.supervisory_timeout_s
        try:
            await self.link.remote(True, timeout)
            self.holds_remote = True
            want = self.config.watchdog_s
            if want is not None:
                self.watchdog_s = await self.link.set_watchdog(want, timeout)
                got = self.watchdog_s
                if got is not None and abs(got - want) > 1e-6 * max(1.0, want):
                    raise DeviceRefused(self.where, f"watchdog set to {want:g} s reads back "
                                        f"{got:g} s")
        except BridgeError as exc:
            await self._on_fault(exc)
            raise
        return await self._exchange(self.command, (), timeout)

    async def local(self) -> SafeReport:
        """Safe state, then hand control back to the front panel."""
        report = await self.safe_state()
        error = await self._hand_back()
        if error is None:
            report.steps.append("local mode")
        else:
            report.errors.append(error)
        return report

    async def _hand_back(self) -> str | None:
        """Local mode (SYST:LOC; RemoteRequest 0 over CAN), bounded by twice the
        supervisory timeout (the request, and asking why it was refused); returns what went
        wrong, or None."""
        timeout = self.config.supervisory_timeout_s
        try:
            async with asyncio.timeout(timeout * 2):
                await self.link.remote(False, timeout)
        except BridgeError as exc:
            return str(exc)
        except TimeoutError:
            return f"{self.where}: local mode timed out"
        self.holds_remote = False
        return None

    async def output(self, on: bool) -> CyclerReading:
        cmd = CyclerCommand(self.command.mode, self.command.setpoint, on)
        return await self._exchange(cmd, (), self.config.supervisory_timeout_s)

    async def set_current(self, current_a: float) -> CyclerReading:
        """One step: current set point (A, + = discharge), clamped, and its readback."""
        lim = self.config.limits
        value, c = clamp(self.where, "current_a", current_a, lim.i_min, lim.i_max)
        self.clamps.add(c)
        cmd = CyclerCommand(CyclerMode.CURRENT, value, self.command.output_on)
        return await self._exchange(cmd, (c,) if c else (), self.config.timeout_s)

    async def set_power(self, power_w: float) -> CyclerReading:
        """One step: power set point (W, + = discharge), clamped, and its readback."""
        lim = self.config.limits
        value, c = clamp(self.where, "power_w", power_w, lim.p_min, lim.p_max)
        self.clamps.add(c)
        cmd = CyclerCommand(CyclerMode.POWER, value, self.command.output_on)
        return await self._exchange(cmd, (c,) if c else (), self.config.timeout_s)

    async def read(self) -> CyclerReading:
        """One step at the unchanged set point."""
        return await self._exchange(self.command, (), self.config.timeout_s)

    async def _exchange(
        self, cmd: CyclerCommand, clamps: tuple[Clamp, ...], timeout_s: float
    ) -> CyclerReading:
        self._check_fault()
        t0 = time.monotonic()
        try:
            m = await self.link.exchange(cmd, timeout_s)
            self._protect(m)
        except BridgeError as exc:
            await self._on_fault(exc)
            raise
        t1 = time.monotonic()
        self.command = cmd
        self.exchanges += 1
        self.last = CyclerReading(t1, m.voltage_v, m.current_a, m.output_on, cmd.mode,
                                  cmd.setpoint, clamps, m.device_limited, t1 - t0)
        return self.last

    def _protect(self, m: CyclerMeasurement) -> None:
        lim = self.config.limits
        if not lim.v_min <= m.voltage_v <= lim.v_max:
            raise ProtectionTrip(self.where, f"voltage {m.voltage_v:.3f} V outside "
                                 f"[{lim.v_min:g}, {lim.v_max:g}] V")

    async def _on_fault(self, exc: BridgeError) -> None:
        if not self.config.safe_on_fault:
            return
        log.warning("%s: fault latched, going to the safe state: %s", self.where, exc)
        self.fault = exc
        await self.safe_state()

    async def safe_state(self) -> SafeReport:
        """Set point zero, output off, confirmed by readback. Never raises; bounded by the
        supervisory timeout (plus one reconnect)."""
        report = SafeReport(self.where)
        self.command = CyclerCommand(CyclerMode.CURRENT, 0.0, False)
        timeout = self.config.supervisory_timeout_s
        for attempt in range(2):  # a garbled reply or a lost link gets one more try
            try:
                async with asyncio.timeout(timeout * 2 + self.config.connect_timeout_s):
                    m = await self.link.exchange(self.command, timeout)
            except (BridgeError, TimeoutError) as exc:
                report.errors.append(str(exc) or f"{self.where}: safe state timed out")
                continue
            report.steps.append("set point 0 A, output off")
            band = self.config.zero_band_a
            report.confirmed = not m.output_on and abs(m.current_a) <= band
            if report.confirmed:
                if report.errors:  # the retry succeeded; keep what went wrong first as a note
                    report.steps.insert(0, f"retried after: {report.errors[0]}")
                    report.errors.clear()
                break
            state = "output on" if m.output_on else "output off"
            report.errors.append(f"{self.where}: device reports {state}, current "
                                 f"{m.current_a:.3f} A (0 A within +-{band:.3g} A; attempt "
                                 f"{attempt + 1})")
            if not m.output_on:  # the reading may predate the opening: a new acquisition
                await asyncio.sleep(ACQUISITION_WAIT_S)
        self.last_safe = report
        return report
