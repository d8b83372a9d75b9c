"""SCPI error queue entries: the standard negative codes (SCPI-99, vol. 2, ch. 21) and the
`<code>,"<text>"` form in which `SYST:ERR?` reports them. Positive codes are the device's
own."""

from __future__ import annotations

import re
from dataclasses import dataclass

from idhil.bridges.errors import DeviceRefused, FrameError

NO_ERROR = 0
COMMAND_ERROR = -100
INVALID_CHARACTER = -101
SYNTAX_ERROR = -102
DATA_TYPE_ERROR = -104
PARAMETER_NOT_ALLOWED = -108
MISSING_PARAMETER = -109
UNDEFINED_HEADER = -113
NUMERIC_DATA_ERROR = -120
INVALID_SUFFIX = -131
SUFFIX_NOT_ALLOWED = -138
INVALID_CHARACTER_DATA = -141
EXECUTION_ERROR = -200
COMMAND_PROTECTED = -203
SETTINGS_CONFLICT = -221
DATA_OUT_OF_RANGE = -222
ILLEGAL_PARAMETER_VALUE = -224
DEVICE_ERROR = -300
SELF_TEST_FAILED = -330
QUEUE_OVERFLOW = -350
INPUT_BUFFER_OVERRUN = -363
QUERY_ERROR = -400
QUERY_UNTERMINATED_INDEFINITE = -440

STANDARD_TEXT: dict[int, str] = {
    NO_ERROR: "No error",
    COMMAND_ERROR: "Command error",
    INVALID_CHARACTER: "Invalid character",
    SYNTAX_ERROR: "Syntax error",
    DATA_TYPE_ERROR: "Data type error",
    PARAMETER_NOT_ALLOWED: "Parameter not allowed",
    MISSING_PARAMETER: "Missing parameter",
    UNDEFINED_HEADER: "Undefined header",
    NUMERIC_DATA_ERROR: "Numeric data error",
    INVALID_SUFFIX: "Invalid suffix",
    SUFFIX_NOT_ALLOWED: "Suffix not allowed",
    INVALID_CHARACTER_DATA: "Invalid character data",
    EXECUTION_ERROR: "Execution error",
    COMMAND_PROTECTED: "Command protected",
    SETTINGS_CONFLICT: "Settings conflict",
    DATA_OUT_OF_RANGE: "Data out of range",
    ILLEGAL_PARAMETER_VALUE: "Illegal parameter value",
    DEVICE_ERROR: "Device-specific error",
    SELF_TEST_FAILED: "Self-test failed",
    QUEUE_OVERFLOW: "Queue overflow",
    INPUT_BUFFER_OVERRUN: "Input buffer overrun",
    QUERY_ERROR: "Query error",
    QUERY_UNTERMINATED_INDEFINITE: "Query UNTERMINATED after indefinite response",
}


@dataclass(frozen=True, slots=True)
class ScpiErrorEntry:
    code: int
    text: str

    @classmethod
    def standard(cls, code: int, detail: str = "") -> ScpiErrorEntry:
        """A standard entry; `detail` follows the standard text after ';' as SCPI allows."""
        text = STANDARD_TEXT.get(code, "Device-specific error")
        return cls(code, f"{text};{detail}" if detail else text)

    def format(self) -> str:
        return f'{self.code},"{self.text.replace(chr(34), chr(39))}"'


def parse_error_entry(where: str, text: str) -> ScpiErrorEntry:
    """`-222,"Data out of range"` -> ScpiErrorEntry (FrameError if not of that form)."""
    code_text, sep, rest = text.strip().partition(",")
    rest = rest.strip()
    if not sep or len(rest) < 2 or rest[0] != '"' or rest[-1] != '"':
        raise FrameError(where, f'expected <code>,"<text>" from SYST:ERR?, got {text!r}')
    try:
        code = int(code_text.strip())
    except ValueError:
        raise FrameError(where, f"error code {code_text!r} is not an integer") from None
    return ScpiErrorEntry(code, rest[1:-1])


_ENTRY = re.compile(r'\s*([+-]?\d+)\s*,\s*"([^"]*)"\s*(,|$)')


def parse_error_list(where: str, text: str) -> list[ScpiErrorEntry]:
    """SYST:ERR:ALL?'s answer, every queued entry in one line (SCPI 1999 vol. 2, 21.8.5:
    `-113,"Undefined header",-222,"Data out of range"`; `0,"No error"` when the queue was
    empty) -> its entries, oldest first (FrameError if not a list of such entries)."""
    out, pos, more = [], 0, True
    while more:
        m = _ENTRY.match(text, pos)
        if m is None:
            raise FrameError(where, f'expected <code>,"<text>"[,...] from SYST:ERR:ALL?, got '
                             f"{text[:80]!r}")
        out.append(ScpiErrorEntry(int(m.group(1)), m.group(2)))
        pos, more = m.end(), bool(m.group(3))
    return out


class ScpiDeviceError(DeviceRefused):
    """The instrument reported an error for a command (from its error queue)."""

    def __init__(self, where: str, entry: ScpiErrorEntry, command: str) -> None:
        super().__init__(where, f"{command!r} -> {entry.code},{entry.text!r}")
        self.entry = entry
        self.command = command
