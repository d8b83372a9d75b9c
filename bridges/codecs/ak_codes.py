"""The AK function codes a test-bed controller answers to.

The control codes below are the common AK set (remote, manual, standby, pause, reset, state,
error list, version). The rest differ from one vendor's controller to the next, so they are
configuration: the defaults are this project's own choice (German mnemonics in the AK
tradition: DRZ = Drehzahl, speed; DRM = Drehmoment, torque), to be mapped onto a real
controller's code list, e.g. a throttle (alpha) demand in place of the torque demand.

The AK watchdog (`watchdog`, `read_watchdog`) is one of them: the time in seconds after
which the controller, in remote mode and not hearing from the host that holds it, drops to
standby on its own (0 = off). Test beds have such a host-communication timeout under
vendor-specific codes; map these two onto yours, or set the site's `dyno_watchdog_s` to 0
when it has none.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from idhil.bridges.errors import BridgeConfigError

GROUPS = {"S": "control", "A": "read", "E": "set"}


@dataclass(frozen=True, slots=True)
class AkCodes:
    remote: str = "SREM"  # S: take remote control
    manual: str = "SMAN"  # S: hand control back to the local panel
    standby: str = "STBY"  # S: standby (drives off)
    pause: str = "SPAU"  # S: pause: idle speed, zero torque demand
    reset: str = "SRES"  # S: reset; clears the error list
    start: str = "SSTA"  # S: start: the dyno follows the speed set point
    stop: str = "SSTP"  # S: stop: back to idle (as pause)
    state: str = "ASTZ"  # A: state -> SREM|SMAN and STBY|SPAU|SSTA|BUSY
    errors: str = "ASTF"  # A: error list -> count, then the error numbers
    version: str = "AVER"  # A: version text
    read_speed: str = "ADRZ"  # A: measured speed, rpm
    read_torque: str = "ADRM"  # A: measured torque, N m
    read_setpoints: str = "ASOL"  # A: speed set point rpm, torque demand N m
    speed_setpoint: str = "EDRZ"  # E: speed set point, rpm
    torque_demand: str = "EDRM"  # E: engine torque demand, N m
    watchdog: str = "EWDG"  # E: AK watchdog time, s (0 = off)
    read_watchdog: str = "AWDG"  # A: AK watchdog time, s

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for f in fields(self):
            code = getattr(self, f.name)
            if len(code) != 4 or not code.isalpha() or not code.isupper():
                raise BridgeConfigError("AkCodes", f"{f.name}={code!r} is not 4 letters A-Z")
            if code[0] not in GROUPS:
                raise BridgeConfigError("AkCodes", f"{f.name}={code!r}: group {code[0]!r} is not "
                                  "S (control), A (read) or E (set)")
            if code in seen:
                raise BridgeConfigError("AkCodes",
                                        f"{code} used for both {seen[code]} and {f.name}")
            seen[code] = f.name
        for name, group in (("state", "A"), ("errors", "A"), ("version", "A"),
                            ("read_speed", "A"), ("read_torque", "A"), ("read_setpoints", "A"),
                            ("read_watchdog", "A"), ("speed_setpoint", "E"),
                            ("torque_demand", "E"), ("watchdog", "E")):
            if getattr(self, name)[0] != group:
                raise BridgeConfigError("AkCodes",
                                        f"{name} must be a {GROUPS[group]} ({group}) code")

    def name_of(self, code: str) -> str | None:
        """The field naming `code`, or None for a code this device does not know."""
        for f in fields(self):
            if getattr(self, f.name) == code:
                return f.name
        return None
