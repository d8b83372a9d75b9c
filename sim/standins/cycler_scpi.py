"""The cycler stand-in's SCPI line interface, as an IEEE 488.2 / SCPI-99 instrument speaks.

    IEEE 488.2 common commands
      *IDN? *RST *TST? *CLS *ESE <n> *ESE? *ESR? *SRE <n> *SRE? *STB? *OPC *OPC? *WAI
    SYSTem:ERRor[:NEXT]?  SYSTem:ERRor:COUNt?  SYSTem:VERSion?       (1999.0)
    SYSTem:REMote | SYSTem:LOCal        settings need remote (-221 Settings conflict otherwise)
    SYSTem:LOCK:REQuest?  SYSTem:LOCK:RELease  SYSTem:LOCK:OWNer?  SYSTem:LOCK:NAME?
    STATus:OPERation|QUEStionable[:EVENt]? :CONDition? :ENABle <n> :ENABle?  STATus:PRESet
    OUTPut[:STATe] ON|OFF|<n>           and OUTPut?
    OUTPut:PROTection:WDOG[:STATe] ON|OFF and ?;  OUTPut:PROTection:WDOG:DELay <s> and ?
    [SOURce]:CURRent <A>                current control, + = discharge (-222 beyond +-200 A)
    [SOURce]:POWer <W>                  power control, + = discharge (-222 beyond +-12 kW)
    [SOURce]:FUNCtion CURR|POW          and the queries CURR? POW? FUNC?
    MEASure:VOLTage?  MEASure:CURRent?  MEASure:POWer?

Numbers take a suffix (`1500 mA`, `2 kW`, `500 MS`) and MIN, MAX or DEF, also as the
argument of the set point and watchdog queries (`CURR? MAX`). Short and long forms in any
case; `;` separates commands on a line, with the SCPI path rule and, leniently, a fall-back
to the root for a relative header that does not resolve.

Each client connection is a session with its own error queue and status registers
(scpi_session). One session at a time controls the instrument (control_lock): a setting
from another is refused with -203 Command protected, as on instruments whose lock is held
by another I/O session; any session may query. A line that does not parse queues its
error and gets no answer, as IEEE 488.2 specifies (the client's read times out); a query
that is refused queues its error and contributes no answer. Commands run one after the
other, so *OPC sets its event bit at once and *WAI has nothing to wait for.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from idhil.bridges.codecs import scpi_errors as se
from idhil.bridges.codecs import scpi_numeric as sn
from idhil.bridges.codecs import scpi_status as ss
from idhil.bridges.codecs.scpi_header import HeaderPattern
from idhil.bridges.codecs.scpi_line import (
    ScpiCommand,
    ScpiLineError,
    format_number,
    parse_line,
)
from idhil.bridges.errors import FrameError, LinkTimeout
from idhil.bridges.transports.byte_stream import ByteStream
from idhil.sim.standins.control_lock import session_name
from idhil.sim.standins.cycler_device import (
    WATCHDOG_DEFAULT_S,
    WATCHDOG_RANGE_S,
    CyclerDevice,
    Mode,
)
from idhil.sim.standins.faults import Faults, send_reply
from idhil.sim.standins.scpi_session import ScpiSession
from idhil.sim.standins.setpoint_log import SetpointLog

WHERE = "cycler stand-in"
SCPI_VERSION = "1999.0"


class _Refused(Exception):
    def __init__(self, code: int, detail: str = "") -> None:
        super().__init__(code, detail)
        self.entry = se.ScpiErrorEntry.standard(code, detail)


@contextlib.contextmanager
def _as_refusal() -> Iterator[None]:
    """A parameter that does not parse is refused with the code its parser names."""
    try:
        yield
    except ScpiLineError as exc:
        raise _Refused(exc.code, exc.problem) from None


@dataclass(slots=True)
class _Line:
    """What a handler sees of the line being run: whose it is, and the answers so far
    (the output queue, for MAV)."""

    session: ScpiSession
    answers: list[str] = field(default_factory=list)


Handler = Callable[[ScpiCommand, _Line], str | None]


@dataclass(frozen=True, slots=True)
class _Entry:
    pattern: HeaderPattern
    handler: Handler
    query_args: bool = False  # a query that takes MIN|MAX|DEF


class CyclerScpi:
    def __init__(
        self, device: CyclerDevice, log: SetpointLog, faults: Faults, delay_s: float = 0.001
    ) -> None:
        self.device = device
        self.log = log
        self.faults = faults
        self.delay_s = delay_s
        self.lines = 0
        # the session of callers that pass none (tests driving handle_line directly)
        self.default_session = device.open_session("LOCAL")
        cfg = device.config
        self._current = sn.NumericRange(-cfg.i_max_a, cfg.i_max_a, 0.0, "A")
        self._power = sn.NumericRange(-cfg.p_max_w, cfg.p_max_w, 0.0, "W")
        self._watchdog = sn.NumericRange(*WATCHDOG_RANGE_S,
                                         cfg.watchdog_s or WATCHDOG_DEFAULT_S, "S")
        self._resolved: dict[tuple[tuple[str, ...], tuple[str, ...], bool], _Entry | None] = {}
        d = device
        table: list[tuple[str, Handler] | tuple[str, Handler, bool]] = [
            ("*IDN?", lambda c, ln: d.config.idn),
            ("*RST", self._rst),
            ("*TST?", self._self_test),
            ("*CLS", lambda c, ln: ln.session.clear()),
            ("*ESE", lambda c, ln: setattr(ln.session, "ese", self._byte(c))),
            ("*ESE?", lambda c, ln: sn.format_integer(ln.session.ese)),
            ("*ESR?", lambda c, ln: sn.format_integer(ln.session.read_esr())),
            # bit 6 of the service request enable cannot be set (IEEE 488.2 11.3.2.3)
            ("*SRE", lambda c, ln: setattr(ln.session, "sre", self._byte(c) & ~ss.STB_MSS)),
            ("*SRE?", lambda c, ln: sn.format_integer(ln.session.sre)),
            ("*STB?", lambda c, ln: sn.format_integer(ln.session.status_byte(bool(ln.answers)))),
            ("*OPC", self._opc),
            ("*OPC?", lambda c, ln: "1"),
            ("*WAI", lambda c, ln: None),
            ("SYSTem:ERRor[:NEXT]?", lambda c, ln: ln.session.pop_error().format()),
            ("SYSTem:ERRor:COUNt?", lambda c, ln: sn.format_integer(len(ln.session.errors))),
            ("SYSTem:ERRor:ALL?", lambda c, ln: ln.session.pop_all_errors()),
            ("SYSTem:VERSion?", lambda c, ln: SCPI_VERSION),
            ("SYSTem:REMote", self._remote),
            ("SYSTem:LOCal", self._local),
            ("SYSTem:LOCK:REQuest?", lambda c, ln: "1" if d.lock.request(ln.session) else "0"),
            ("SYSTem:LOCK:RELease", self._release),
            ("SYSTem:LOCK:OWNer?", lambda c, ln: f'"{d.lock.owner_name()}"'),
            ("SYSTem:LOCK:NAME?", lambda c, ln: f'"{ln.session.name}"'),
            ("STATus:OPERation[:EVENt]?",
             lambda c, ln: sn.format_integer(ln.session.operation.read_event())),
            ("STATus:OPERation:CONDition?", lambda c, ln: sn.format_integer(d.conditions()[0])),
            ("STATus:OPERation:ENABle",
             lambda c, ln: setattr(ln.session.operation, "enable", self._word(c))),
            ("STATus:OPERation:ENABle?",
             lambda c, ln: sn.format_integer(ln.session.operation.enable)),
            ("STATus:QUEStionable[:EVENt]?",
             lambda c, ln: sn.format_integer(ln.session.questionable.read_event())),
            ("STATus:QUEStionable:CONDition?",
             lambda c, ln: sn.format_integer(d.conditions()[1])),
            ("STATus:QUEStionable:ENABle",
             lambda c, ln: setattr(ln.session.questionable, "enable", self._word(c))),
            ("STATus:QUEStionable:ENABle?",
             lambda c, ln: sn.format_integer(ln.session.questionable.enable)),
            ("STATus:PRESet", lambda c, ln: ln.session.preset()),
            ("OUTPut[:STATe]", self._output),
            ("OUTPut[:STATe]?", lambda c, ln: "1" if d.output_on else "0"),
            ("OUTPut:PROTection:WDOG[:STATe]", self._watchdog_state),
            ("OUTPut:PROTection:WDOG[:STATe]?", lambda c, ln: "1" if d.watchdog_on else "0"),
            ("OUTPut:PROTection:WDOG:DELay", self._watchdog_delay),
            ("OUTPut:PROTection:WDOG:DELay?",
             lambda c, ln: self._range_query(c, self._watchdog, d.watchdog_s), True),
            ("[SOURce]:CURRent[:LEVel][:IMMediate][:AMPLitude]", self._set_current),
            ("[SOURce]:CURRent[:LEVel][:IMMediate][:AMPLitude]?",
             lambda c, ln: self._range_query(c, self._current, d.current_set_a), True),
            ("[SOURce]:POWer[:LEVel][:IMMediate][:AMPLitude]", self._set_power),
            ("[SOURce]:POWer[:LEVel][:IMMediate][:AMPLitude]?",
             lambda c, ln: self._range_query(c, self._power, d.power_set_w), True),
            ("[SOURce]:FUNCtion[:MODE]", self._function),
            ("[SOURce]:FUNCtion[:MODE]?", lambda c, ln: d.mode.value),
            ("MEASure[:SCALar]:VOLTage[:DC]?", lambda c, ln: format_number(d.measure()[0])),
            ("MEASure[:SCALar]:CURRent[:DC]?", lambda c, ln: format_number(d.measure()[1])),
            ("MEASure[:SCALar]:POWer[:DC]?", self._measure_power),
        ]
        self._table = [_Entry(HeaderPattern(p), h, *rest) for p, h, *rest in table]

    # -- parameters ----------------------------------------------------------------------
    def _one_arg(self, c: ScpiCommand) -> str:
        if not c.args:
            raise _Refused(se.MISSING_PARAMETER)
        if len(c.args) > 1:
            raise _Refused(se.PARAMETER_NOT_ALLOWED)
        return c.args[0]

    def _number(self, c: ScpiCommand, rng: sn.NumericRange) -> float:
        arg = self._one_arg(c)
        with _as_refusal():
            return sn.parse_numeric(WHERE, arg, rng)

    def _byte(self, c: ScpiCommand) -> int:
        arg = self._one_arg(c)
        with _as_refusal():
            return sn.parse_integer(WHERE, arg, 0, 255)

    def _word(self, c: ScpiCommand) -> int:
        arg = self._one_arg(c)
        with _as_refusal():
            return sn.parse_integer(WHERE, arg, 0, 32767)

    def _boolean(self, c: ScpiCommand) -> bool:
        arg = self._one_arg(c)
        with _as_refusal():
            return sn.parse_boolean(WHERE, arg)

    def _range_query(self, c: ScpiCommand, rng: sn.NumericRange, value: float) -> str:
        if not c.args:
            return format_number(value)
        name = sn.range_word(self._one_arg(c))
        if name is None:
            raise _Refused(se.INVALID_CHARACTER_DATA, f"{c.args[0]!r}: MIN, MAX or DEF")
        return format_number(rng.word(name))

    # -- control -------------------------------------------------------------------------
    def _refusal(self, ln: _Line, needs_remote: bool = True) -> _Refused | None:
        """Why this session may not change the instrument now, or None (and then it holds
        control, taken implicitly if nobody did)."""
        d = self.device
        if d.lock.held_by_other(ln.session):
            return _Refused(se.COMMAND_PROTECTED,
                            f"instrument locked by another I/O session ({d.lock.owner_name()})")
        if needs_remote and not d.remote:
            return _Refused(se.SETTINGS_CONFLICT, "local mode; send SYST:REM first")
        if d.remote:
            d.lock.take(ln.session)
        return None

    def _control(self, ln: _Line, needs_remote: bool = True) -> None:
        refused = self._refusal(ln, needs_remote)
        if refused is not None:
            raise refused

    def _rst(self, c: ScpiCommand, ln: _Line) -> None:
        self._control(ln)
        self.device.reset()
        self.log.record("output", 0.0, True, "scpi")

    def _self_test(self, c: ScpiCommand, ln: _Line) -> str:
        self._control(ln, needs_remote=False)
        result = self.device.self_test()
        if result:
            ln.session.push_error(se.ScpiErrorEntry.standard(se.SELF_TEST_FAILED,
                                                             f"device error {result}"))
        return sn.format_integer(result)

    def _opc(self, c: ScpiCommand, ln: _Line) -> None:
        ln.session.esr |= ss.ESR_OPC  # nothing runs overlapped: every operation is complete

    def _remote(self, c: ScpiCommand, ln: _Line) -> None:
        self._control(ln, needs_remote=False)
        self.device.remote = True
        self.device.lock.take(ln.session)

    def _local(self, c: ScpiCommand, ln: _Line) -> None:
        self._control(ln, needs_remote=False)
        self.device.remote = False
        self.device.lock.drop(ln.session)  # the front panel has control now

    def _release(self, c: ScpiCommand, ln: _Line) -> None:
        self._control(ln, needs_remote=False)
        self.device.lock.release(ln.session)

    def _output(self, c: ScpiCommand, ln: _Line) -> None:
        on = self._boolean(c)
        refused = self._refusal(ln)
        self.log.record("output", float(on), refused is None, "scpi")
        if refused is not None:
            raise refused
        self.device.set_output(on)

    def _watchdog_state(self, c: ScpiCommand, ln: _Line) -> None:
        on = self._boolean(c)
        self._control(ln)
        self.device.watchdog_on = on

    def _watchdog_delay(self, c: ScpiCommand, ln: _Line) -> None:
        value = self._number(c, self._watchdog)
        self._control(ln)
        lo, hi = WATCHDOG_RANGE_S
        if not lo <= value <= hi:
            raise _Refused(se.DATA_OUT_OF_RANGE, f"{value:g} s outside {lo:g}-{hi:g} s")
        self.device.watchdog_s = value

    def _setpoint(self, c: ScpiCommand, ln: _Line, name: str, rng: sn.NumericRange) -> float:
        value = self._number(c, rng)
        ok = rng.minimum <= value <= rng.maximum
        refused = self._refusal(ln)
        self.log.record(name, value, ok and refused is None, "scpi")
        if refused is not None:
            raise refused
        if not ok:
            raise _Refused(se.DATA_OUT_OF_RANGE, f"{value:g} beyond +-{rng.maximum:g}")
        return value

    def _set_current(self, c: ScpiCommand, ln: _Line) -> None:
        self.device.current_set_a = self._setpoint(c, ln, "current_a", self._current)
        self.device.mode = Mode.CURRENT

    def _set_power(self, c: ScpiCommand, ln: _Line) -> None:
        self.device.power_set_w = self._setpoint(c, ln, "power_w", self._power)
        self.device.mode = Mode.POWER

    def _function(self, c: ScpiCommand, ln: _Line) -> None:
        word = self._one_arg(c).upper()
        modes = {"CURR": Mode.CURRENT, "CURRENT": Mode.CURRENT, "POW": Mode.POWER,
                 "POWER": Mode.POWER}
        if word not in modes:
            raise _Refused(se.ILLEGAL_PARAMETER_VALUE, f"FUNC {word}")
        self._control(ln)
        self.device.mode = modes[word]

    def _measure_power(self, c: ScpiCommand, ln: _Line) -> str:
        v, i = self.device.measure()
        return format_number(v * i)

    # -- dispatch ------------------------------------------------------------------------
    def _find(self, c: ScpiCommand) -> _Entry | None:
        key = (c.nodes, c.written, c.query)
        if key in self._resolved:
            return self._resolved[key]
        found: _Entry | None = None
        for nodes in (c.nodes, c.written):
            for entry in self._table:
                if found is None and entry.pattern.matches(nodes, c.query):
                    found = entry
        if len(self._resolved) < 1024:  # headers a client uses repeat; garbage must not grow it
            self._resolved[key] = found
        return found

    def handle_line(self, line: bytes, session: ScpiSession | None = None) -> bytes | None:
        """The response line to one program line from `session`, or None when it has no
        answers (no queries, or it did not parse)."""
        self.lines += 1
        d = self.device
        ln = _Line(session or self.default_session)
        controlling = d.lock.holds(ln.session)
        try:
            self._run(line, ln)
        finally:
            if controlling or d.lock.holds(ln.session):
                d.touch()  # only the controlling session's traffic feeds the watchdog
            d.publish_status()
        if not ln.answers:
            return None
        return (";".join(ln.answers) + "\n").encode("ascii")

    def _run(self, line: bytes, ln: _Line) -> None:
        s = ln.session
        try:
            commands = parse_line(WHERE, line)
        except ScpiLineError as exc:
            s.push_error(se.ScpiErrorEntry.standard(exc.code, exc.problem))
            return
        indefinite = False  # an *IDN? answer must end the response (IEEE 488.2 8.7.2)
        for c in commands:
            entry = self._find(c)
            if entry is None:
                code = se.UNDEFINED_HEADER
                if any(e.pattern.matches(c.nodes, not c.query) for e in self._table):
                    code = se.PARAMETER_NOT_ALLOWED if c.query else se.COMMAND_ERROR
                s.push_error(se.ScpiErrorEntry.standard(code, c.text))
                return  # a parse-level error discards the rest of the line
            if c.query and c.args and not entry.query_args:
                s.push_error(se.ScpiErrorEntry.standard(se.PARAMETER_NOT_ALLOWED, c.text))
                return
            if c.query and indefinite:
                s.push_error(se.ScpiErrorEntry.standard(se.QUERY_UNTERMINATED_INDEFINITE,
                                                        c.text))
                return
            try:
                out = entry.handler(c, ln)
            except _Refused as exc:
                s.push_error(exc.entry)
                continue
            if c.query and out is not None:
                ln.answers.append(out)
                indefinite = c.nodes == ("*IDN",)

    async def session(self, stream: ByteStream) -> None:
        """Serve one client until it hangs up; its session ends with it (and so does any
        control it held)."""
        session = self.device.open_session(session_name(stream))
        try:
            await self._serve(stream, session)
        finally:
            self.device.detach(session)

    async def _serve(self, stream: ByteStream, session: ScpiSession) -> None:
        while True:
            try:
                line = await stream.read_until(b"\n", timeout=3600.0)
            except LinkTimeout:
                continue
            except FrameError:
                session.push_error(se.ScpiErrorEntry.standard(se.INPUT_BUFFER_OVERRUN))
                continue
            if self.faults.take_hang_up():
                await stream.close()
                return
            reply = self.handle_line(line, session)
            if reply is not None:
                await send_reply(stream, self.faults, reply, self.delay_s)

