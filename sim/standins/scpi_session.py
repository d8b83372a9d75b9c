"""What an SCPI instrument keeps for each I/O session: its error queue and its status
registers (IEEE 488.2 Standard Event Status Register and its enable, the service request
enable, and the event and enable registers of SCPI's OPERation and QUEStionable groups).

Each session has its own, as instruments with several interfaces keep them: a client that
only watches reads its own errors and never drains the controlling client's. The device's
own events (a watchdog trip, a protection fault, a dropped CAN frame) reach every session.
A session starts with PON set: seen from it, the instrument has come on since it last
looked.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from idhil.bridges.codecs import scpi_errors as se
from idhil.bridges.codecs import scpi_status as ss
from idhil.sim.standins.control_lock import IoSession

ERROR_QUEUE_LEN = 20


@dataclass(slots=True)
class EventRegister:
    """A condition register seen through positive-transition filtering into a latched
    event register, summarised through an enable mask (SCPI-99 vol. 1 section 9.3)."""

    condition: int = 0
    event: int = 0
    enable: int = 0

    def observe(self, condition: int) -> None:
        self.event |= condition & ~self.condition
        self.condition = condition

    def read_event(self) -> int:
        """The event register, cleared by reading it."""
        value, self.event = self.event, 0
        return value

    @property
    def summary(self) -> bool:
        return bool(self.event & self.enable)


@dataclass(eq=False, slots=True)
class ScpiSession(IoSession):
    errors: deque[se.ScpiErrorEntry] = field(default_factory=deque)
    esr: int = ss.ESR_PON
    ese: int = 0
    sre: int = 0
    operation: EventRegister = field(default_factory=EventRegister)
    questionable: EventRegister = field(default_factory=EventRegister)

    def push_error(self, entry: se.ScpiErrorEntry) -> None:
        """Queue an entry and set its event bit; a full queue keeps its first 19 entries
        and ends in -350 Queue overflow (SCPI-99 vol. 2 section 21.8)."""
        self.esr |= ss.esr_bit(entry.code)
        if len(self.errors) >= ERROR_QUEUE_LEN - 1:
            if len(self.errors) == ERROR_QUEUE_LEN - 1:
                self.errors.append(se.ScpiErrorEntry.standard(se.QUEUE_OVERFLOW))
            return
        self.errors.append(entry)

    def pop_error(self) -> se.ScpiErrorEntry:
        return self.errors.popleft() if self.errors else se.ScpiErrorEntry.standard(se.NO_ERROR)

    def pop_all_errors(self) -> str:
        """SYST:ERR:ALL? (SCPI 1999 vol. 2, 21.8.5): every queued entry, oldest first, in one
        comma-separated line, and the queue emptied; `0,"No error"` when it was empty."""
        entries = [self.pop_error()]
        while self.errors:
            entries.append(self.errors.popleft())
        return ",".join(e.format() for e in entries)

    def read_esr(self) -> int:
        value, self.esr = self.esr, 0
        return value

    def clear(self) -> None:
        """*CLS: the error queue and every event register; enables stay."""
        self.errors.clear()
        self.esr = 0
        self.operation.event = 0
        self.questionable.event = 0

    def preset(self) -> None:
        """STATus:PRESet: the SCPI groups' enables to zero."""
        self.operation.enable = 0
        self.questionable.enable = 0

    def observe(self, operation: int, questionable: int) -> None:
        self.operation.observe(operation)
        self.questionable.observe(questionable)

    def status_byte(self, message_available: bool) -> int:
        return ss.status_byte(self.esr, self.ese, self.sre, errors=bool(self.errors),
                              mav=message_available, ques=self.questionable.summary,
                              oper=self.operation.summary)
