"""The battery cycler the cycler stand-in simulates: output on/off, current or power
control, its protection limits, a communication watchdog, the lock that gives one I/O
session control, and one cell (the Thevenin model) on its terminals, advanced on the
device's own clock. Errors go to the error queue of each session attached (scpi_session).

Current is positive on discharge, as in the cell model. The cycler holds the terminal
voltage inside its voltage window by reducing the current (the usual constant-voltage
limit); the hardware range is 0-60 V and +-200 A, the window defaults to the cell's own
2.0-3.6 V. A set point beyond the hardware range is refused (SCPI -222) or, over CAN,
clamped and flagged.

Physics, as the case study's battery site has it (sim/rig.py, `config.rig`): the output
current follows the set point through the cycler's current loop within each 10 ms period
(sim/cycler.py), the cell carries the period's mean current, and what the cycler reports
(MEAS:VOLT?, MEAS:CURR?, the CAN feedback) is its last acquisition, the period's mean
voltage and current with the sensors' noise and resolution (sim/sensor.py), drawn from
`config.seed`. With an ideal rig (`rig = IDEAL`) the current is the set point at once and a
reading is the exact value of the moment. Run-to-run variation is the campaign's (its model
sites'); a stand-in starts from its own `initial_soc`.

The watchdog (OUTPut:PROTection:WDOG, as on Keysight's N6700 supplies) counts only the
traffic of the session in control: a client that merely watches does not keep the output
on after the controller has fallen silent.

Status conditions (STATus:OPERation / STATus:QUEStionable):
    OPER bit 8  output on              QUES bit 0  voltage window limiting the current (CV)
    OPER bit 10 an I/O session holds   QUES bit 9  output turned off by a protection
                the lock (Keysight's)              (watchdog, internal fault) until on again

Device-specific error numbers (SYST:ERR?):
    301 communication watchdog: no command from the controlling session for the watchdog
        delay with the output on; output off
    302 CAN command frame dropped: wrong DLC or checksum
    303 CAN command counter error (a repeated frame ignored, or frames lost)
    304 internal fault (injected: `inject_fault`, SIGUSR1 to `idhil standin`): output off
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from enum import StrEnum

from idhil.bridges.codecs import scpi_errors as se
from idhil.sim import battery_cell as bc
from idhil.sim.cycler import CurrentLoop
from idhil.sim.network import stream_id
from idhil.sim.rig import RigParams
from idhil.sim.run_conditions import SENSOR_SALT
from idhil.sim.sensor import Sensor
from idhil.sim.standins.control_lock import ControlLock
from idhil.sim.standins.scpi_session import ScpiSession

log = logging.getLogger(__name__)

ERR_WATCHDOG = 301
ERR_CAN_FRAME = 302
ERR_CAN_COUNTER = 303
ERR_INTERNAL = 304
OPER_OUTPUT_ON = 1 << 8
OPER_LOCKED = 1 << 10
QUES_VOLTAGE_LIMIT = 1 << 0
QUES_PROTECTION = 1 << 9
WATCHDOG_RANGE_S = (0.01, 3600.0)
WATCHDOG_DEFAULT_S = 2.0


class Mode(StrEnum):
    CURRENT = "CURR"
    POWER = "POW"


@dataclass(frozen=True, slots=True)
class CyclerDeviceConfig:
    dt_s: float = 0.01
    v_range: tuple[float, float] = (0.0, 60.0)  # hardware, V
    i_max_a: float = 200.0  # hardware, either direction
    p_max_w: float = 12000.0  # 60 V x 200 A
    v_window: tuple[float, float] | None = None  # protection window; None: the cell's
    watchdog_s: float | None = WATCHDOG_DEFAULT_S  # at power-on and *RST; None: off
    initial_remote: bool = False
    initial_soc: float = 0.8
    idn: str = "idhil,cycler stand-in,SIM0001,1.0"
    cell: bc.CellParams = field(default_factory=bc.CellParams)
    rig: RigParams = field(default_factory=RigParams)  # the current loop, the sensors
    seed: int = 0  # of the sensors' noise


@dataclass(slots=True)
class CyclerDevice:
    config: CyclerDeviceConfig = field(default_factory=CyclerDeviceConfig)
    remote: bool = False
    output_on: bool = False
    mode: Mode = Mode.CURRENT
    current_set_a: float = 0.0
    power_set_w: float = 0.0
    limit_active: bool = False
    last_command_t: float = field(default_factory=time.monotonic)
    lock: ControlLock = field(default_factory=ControlLock)
    sessions: list[ScpiSession] = field(default_factory=list)
    watchdog_on: bool = True
    watchdog_s: float = WATCHDOG_DEFAULT_S
    protection_tripped: bool = False
    internal_fault: bool = False  # latched by inject_fault, cleared by *RST; fails *TST?
    cell_state: bc.CellState | None = None
    ticks: int = 0
    output_current_a: float = 0.0  # what the power stage drives now (the loop's state)
    reading: tuple[float, float] = (0.0, 0.0)  # the last acquisition: (V, A)
    v_window: tuple[float, float] = field(init=False)
    _decay: tuple[tuple[float, float], ...] = field(init=False, repr=False)
    _loop: CurrentLoop = field(init=False, repr=False)
    _sensors: tuple[Sensor, Sensor] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        cfg = self.config
        self.remote = cfg.initial_remote
        self.cell_state = bc.initial_state(cfg.cell, cfg.initial_soc)
        self._decay = bc.rc_decay(cfg.cell, cfg.dt_s)
        cell = cfg.cell
        self.v_window = cfg.v_window or (cell.v_min, cell.v_max)
        self._loop = cfg.rig.current_loop(cfg.dt_s)
        self._sensors = (
            Sensor(cfg.rig.cell_voltage(), (cfg.seed, stream_id("V_cell"), SENSOR_SALT)),
            Sensor(cfg.rig.cell_current(), (cfg.seed, stream_id("I_cell"), SENSOR_SALT)),
        )
        self.reading = (self.emf(), 0.0)
        self._reset_watchdog()

    # -- sessions, errors, status --------------------------------------------------------
    def open_session(self, name: str) -> ScpiSession:
        """A new I/O session with its own error queue and status, attached to the device."""
        session = ScpiSession(name)
        self.sessions.append(session)
        return session

    def detach(self, session: ScpiSession) -> None:
        """A session ends: it no longer gets errors, and gives up control if it held it."""
        if session in self.sessions:
            self.sessions.remove(session)
        self.lock.drop(session)

    def push_error(self, entry: se.ScpiErrorEntry) -> None:
        """An event of the device itself: into every session's error queue."""
        for s in self.sessions:
            s.push_error(entry)

    def conditions(self) -> tuple[int, int]:
        """(OPERation, QUEStionable) condition registers now."""
        oper = (OPER_OUTPUT_ON if self.output_on else 0) | (
            OPER_LOCKED if self.lock.owner is not None else 0)
        ques = (QUES_VOLTAGE_LIMIT if self.limit_active else 0) | (
            QUES_PROTECTION if self.protection_tripped else 0)
        return oper, ques

    def publish_status(self) -> None:
        oper, ques = self.conditions()
        for s in self.sessions:
            s.observe(oper, ques)

    def set_output(self, on: bool) -> None:
        if on:
            self.protection_tripped = False
        self.output_on = on

    def _protection_off(self, entry: se.ScpiErrorEntry) -> None:
        log.warning("cycler stand-in: output off by its protection (%d %s)", entry.code,
                    entry.text)
        self.output_on = False
        self.protection_tripped = True
        self.push_error(entry)

    def _reset_watchdog(self) -> None:
        self.watchdog_on = self.config.watchdog_s is not None
        self.watchdog_s = self.config.watchdog_s or WATCHDOG_DEFAULT_S

    def self_test(self) -> int:
        """*TST?: 0 when the device passes; else the number of what failed (an internal
        fault since the last *RST, a terminal voltage outside the measurement range)."""
        if self.internal_fault:
            return ERR_INTERNAL
        v, _ = self.measure()
        lo, hi = self.config.v_range
        return 0 if lo <= v <= hi else ERR_INTERNAL

    # -- electrical state ----------------------------------------------------------------
    def emf(self) -> float:
        assert self.cell_state is not None
        return bc.emf(self.config.cell, self.cell_state)

    def applied_current(self) -> float:
        """The current the cycler drives now (A, + = discharge), within the hardware range
        and the voltage window; sets `limit_active` when a limit cut the set point."""
        if not self.output_on:
            self.limit_active = False
            return 0.0
        cell = self.config.cell
        e = self.emf()
        if self.mode is Mode.CURRENT:
            want = self.current_set_a
        else:
            want = bc.current_for_power(cell, e, self.power_set_w)
        v_lo, v_hi = self.v_window
        lo = max(-self.config.i_max_a, (e - v_hi) / cell.r0_ohm)
        hi = min(self.config.i_max_a, (e - v_lo) / cell.r0_ohm)
        i = min(max(want, lo), hi) if lo <= hi else 0.0
        self.limit_active = abs(i - want) > 1e-9
        return i

    def measure(self) -> tuple[float, float]:
        """(terminal voltage V, current A) as the cycler reports them now: its last
        acquisition (an ideal rig: the exact values of the moment)."""
        i = self.applied_current()  # also brings `limit_active` up to date
        if self.config.rig.ideal:
            return self.emf() - self.config.cell.r0_ohm * i, i
        return self.reading

    def inject_fault(self) -> None:
        """A fault of the device itself (injected: SIGUSR1 to `idhil standin`): output off
        and an error in the queue, as a protection trip of the cycler would."""
        self.internal_fault = True
        self._protection_off(se.ScpiErrorEntry(ERR_INTERNAL, "Internal fault;output off"))

    def touch(self) -> None:
        """Traffic from the session in control: feeds the watchdog."""
        self.last_command_t = time.monotonic()

    def reset(self) -> None:
        """*RST: output off, set points zero, current mode, the watchdog and the fault latch
        as at power-on (remote mode and the lock are kept)."""
        self.output_on = False
        self.mode = Mode.CURRENT
        self.current_set_a = 0.0
        self.power_set_w = 0.0
        self.internal_fault = False
        self._reset_watchdog()

    def tick(self) -> None:
        cfg = self.config
        if (self.output_on and self.watchdog_on
                and time.monotonic() - self.last_command_t > self.watchdog_s):
            self._protection_off(
                se.ScpiErrorEntry(ERR_WATCHDOG, "Communication watchdog;output off"))
        i = self.applied_current()
        assert self.cell_state is not None
        if not cfg.rig.ideal:
            # The loop follows the set point within the period; an open output carries no
            # current at once (its contactor).
            i_end, i = self._loop.step(self.output_current_a, i) if self.output_on else (0.0, 0.0)
            self.output_current_a = i_end
            v = self.emf() - cfg.cell.r0_ohm * i
            self.reading = (self._sensors[0].read(v), self._sensors[1].read(i))
        self.cell_state = bc.step(cfg.cell, self.cell_state, i, cfg.dt_s, self._decay)
        self.ticks += 1
        self.publish_status()
