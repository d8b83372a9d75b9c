"""What both stand-ins' CAN faces share: one command frame in, one feedback frame out for
each, with the end-to-end counter checked on the way in and advanced on the way out
(bridges/codecs/e2e.py). A restart of the counter after a silence longer than ``new_sequence_s``
is a new sequence, not an error: a driver that reconnects starts counting again."""

from __future__ import annotations

import time

import can

from idhil.bridges.codecs.can_codec import MessageCodec
from idhil.bridges.codecs.e2e import CounterCheck, next_counter
from idhil.bridges.errors import FrameError
from idhil.sim.standins.faults import Faults
from idhil.sim.standins.setpoint_log import SetpointLog


class CanEndpoint:
    """Subclasses say what a decoded command does (`apply`), which feedback it gets
    (`answer`) and how the device records a dropped frame or a counter gap."""

    def __init__(self, dbc: str, command: str, feedback: str, log: SetpointLog,
                 faults: Faults, new_sequence_s: float) -> None:
        self.log = log
        self.faults = faults
        self.command = MessageCodec(dbc, command, f"{dbc} stand-in CAN")
        self.feedback = MessageCodec(dbc, feedback, f"{dbc} stand-in CAN")
        self.counter = CounterCheck()
        self.new_sequence_s = new_sequence_s
        self.last_command_t = -1e9  # time.monotonic() of the last command decoded
        self._fb_counter = 15
        self.dropped = 0
        self.frames = 0

    def handle(self, msg: can.Message) -> list[can.Message]:
        if msg.arbitration_id != self.command.frame_id:
            return []  # other traffic on the bus
        try:
            v = self.command.decode(msg)
        except FrameError as exc:
            self.dropped += 1
            self.frame_dropped(exc)
            return []
        self.frames += 1
        now = time.monotonic()
        if now - self.last_command_t > self.new_sequence_s:
            self.counter.reset()
        self.last_command_t = now
        self.command_arrived(now)
        counter = int(v["Counter"])
        gap = self.counter.check(counter)
        if gap != 0:
            self.counter_gap(gap)
        if gap >= 0:
            self.apply(v)
        return self.answer(counter)

    def send_feedback(self, values: dict[str, float]) -> list[can.Message]:
        """The feedback frame for these signal values, counter advanced (unless a fault
        repeats it), shaped by the faults the stand-in has been told to show."""
        if not self.faults.take_repeated_counter():
            self._fb_counter = next_counter(self._fb_counter)
        frame = self.faults.mangle_frame(self.feedback.encode(values, self._fb_counter))
        return [] if frame is None else [frame]

    def command_arrived(self, now: float) -> None:
        """A well-formed command frame arrived at time.monotonic() ``now``."""

    def frame_dropped(self, exc: FrameError) -> None:
        raise NotImplementedError

    def counter_gap(self, gap: int) -> None:
        raise NotImplementedError

    def apply(self, v: dict[str, float]) -> None:
        raise NotImplementedError

    def answer(self, echo: int) -> list[can.Message]:
        raise NotImplementedError
