"""A co-simulation FMU (FMI 2.0 or 3.0) as a site drives it, through fmpy.

`describe` reads an FMU's model description and refuses, in one line naming the problem, what
a site cannot drive: a file that is not an FMU, an FMU without co-simulation (model exchange
only), an FMI version other than 2.0 and 3.0, no binary for this platform, a variable the
site needs that the FMU lacks or that is not a Real (FMI 2.0) / Float64 (FMI 3.0) of the
right causality, and a declared unit that cannot be converted to the SI unit the site couples
in. Every such variable is listed in the one line, so one `check` names them all.

Units: a unit the FMU defines with a BaseUnit of the SI unit's base-unit exponents is
converted by its factor and offset (FMI: value in base units = factor * value + offset), so
"km/h" (factor 1/3.6), "kW" (1000) and "%" (0.01) are accepted and idhil couples in SI; one
of other exponents is refused. A unit the FMU names without defining it is taken by its name:
a spelling of the SI unit, or one of `NAMED` (km/h, kph, kW, kN, kN.m, km, %); any other is
refused. A variable without a unit is taken as it comes.

`FmuInstance` is the handful of FMI calls a step needs (set the inputs, do the step, get the
outputs, save and restore the state), on buffers allocated once, so a step costs three calls
into the FMU and no per-call allocation. Whatever the FMU logs goes to this module's logger
(at INFO at most); the last warning or error it logged is added to the line a failure
raises.

References: FMI 2.0.4 and FMI 3.0.1 standards (modelica.github.io/fmi-standard),
sections "Co-Simulation" and "Getting and Setting the Complete FMU State".
"""

from __future__ import annotations

import ctypes
import logging
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from idhil.runtime.config.toml import ConfigError
from idhil.runtime.sites.protocol import StepFailed

log = logging.getLogger(__name__)

# SI units as base-unit exponents (kg, m, s, A, K, mol, cd, rad) and the spellings of each
# that an FMU without unit definitions may use (Modelica's are the first).
SI_UNITS: dict[str, tuple[tuple[int, ...], frozenset[str]]] = {
    "W": ((1, 2, -3, 0, 0, 0, 0, 0), frozenset({"W"})),
    "m/s": ((0, 1, -1, 0, 0, 0, 0, 0), frozenset({"m/s", "m.s-1"})),
    "N.m": ((1, 2, -2, 0, 0, 0, 0, 0), frozenset({"N.m", "Nm", "N*m", "N·m"})),
    "N": ((1, 1, -2, 0, 0, 0, 0, 0), frozenset({"N"})),
    "m": ((0, 1, 0, 0, 0, 0, 0, 0), frozenset({"m"})),
    "1": ((0, 0, 0, 0, 0, 0, 0, 0), frozenset({"1", ""})),
}
# Units an FMU may name without defining them: name -> (SI unit, factor, offset).
NAMED: dict[str, tuple[str, float, float]] = {
    "km/h": ("m/s", 1 / 3.6, 0.0), "kph": ("m/s", 1 / 3.6, 0.0), "kW": ("W", 1e3, 0.0),
    "kN": ("N", 1e3, 0.0), "kN.m": ("N.m", 1e3, 0.0), "km": ("m", 1e3, 0.0),
    "%": ("1", 0.01, 0.0),
}  # fmt: skip
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_REAL = {"2.0": "Real", "3.0": "Float64"}


class FmuError(ConfigError):
    """An FMU the site cannot use; the message starts with the config key that names it."""


class FmuStepFailed(FmuError, StepFailed):
    """The FMU failed a step (doStep returned discard/error/fatal, or asked to terminate)."""


class StepRefused(Exception):
    """An FMI 3.0 doStep that returned OK but asked the importer to terminate."""


@dataclass(frozen=True)
class Port:
    """One coupled variable: the site's name for it, the FMU's, its value reference, and how
    its declared unit maps to SI: si = factor * value + offset."""

    signal: str
    variable: str
    vr: int
    factor: float = 1.0
    offset: float = 0.0

    @property
    def scaled(self) -> bool:
        return self.factor != 1.0 or self.offset != 0.0


@dataclass(frozen=True)
class FmuInterface:
    """What the model description says, checked: enough to instantiate and step the FMU."""

    path: Path
    key: str  # the config key that named the FMU, for error lines
    fmi_version: str  # "2.0" or "3.0"
    model_identifier: str
    guid: str  # FMI 2.0 guid / FMI 3.0 instantiationToken
    can_restore: bool  # canGetAndSetFMUstate
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]

    @property
    def name(self) -> str:
        return self.path.name


def describe(
    path: str | Path, key: str, inputs: Mapping[str, str], outputs: Mapping[str, str],
    units: Mapping[str, str],
) -> FmuInterface:
    """Check the FMU at `path` for a site: `inputs`/`outputs` map the site's signal names to the
    FMU's variable names, `units` the signal names to SI unit names (keys of SI_UNITS).
    Raises FmuError (a ConfigError: exit 2 at the command line) naming what is wrong."""
    p = Path(path)
    md = _read(p, key)
    where = f"{key}: {p.name}"
    if md.fmiVersion not in _REAL:
        raise FmuError(f"{where} is FMI {md.fmiVersion}; idhil drives FMI 2.0 and 3.0 FMUs")
    cs = md.coSimulation
    if cs is None:
        kinds = "model exchange" if md.modelExchange is not None else "no interface"
        raise FmuError(f"{where} offers {kinds} only; idhil needs a co-simulation FMU "
                       "(export it for co-simulation)")
    _check_platform(p, where)
    variables = {v.name: v for v in md.modelVariables}
    definitions = {u.name: u for u in md.unitDefinitions}
    real = _REAL[md.fmiVersion]
    found, problems = [], []
    for wanted, causality in ((inputs, "input"), (outputs, "output")):
        ports = []
        for signal, name in wanted.items():
            v = variables.get(name)
            if v is None:
                problems.append(f"has no variable '{name}' (for {signal}), map "
                                f"{key}_variables.{signal} to one of its {causality}s")
            elif v.causality != causality:
                problems.append(f"variable '{name}' (for {signal}) is {v.causality}, not "
                                f"{causality}")
            elif v.type != real:
                problems.append(f"variable '{name}' (for {signal}) is {v.type}; idhil couples "
                                f"{real} variables")
            else:
                scale = _unit_scale(v, signal, units.get(signal), definitions)
                if isinstance(scale, str):
                    problems.append(scale)
                else:
                    ports.append(Port(signal, name, int(v.valueReference), *scale))
        found.append(tuple(ports))
    if problems:
        raise FmuError(f"{where}: " + "; ".join(problems))
    return FmuInterface(p, key, md.fmiVersion, cs.modelIdentifier, md.guid,
                        bool(cs.canGetAndSetFMUstate), found[0], found[1])


def _read(p: Path, key: str) -> Any:
    if not p.is_file():
        raise FmuError(f"{key}: {p} does not exist")
    try:
        from fmpy import read_model_description
    except ImportError:
        raise FmuError(f"{key}: running an FMU needs fmpy: pip install 'idhil[fmu]'") from None
    if not zipfile.is_zipfile(p):
        raise FmuError(f"{key}: {p.name} is not an FMU (not a zip archive)")
    try:
        return read_model_description(p)
    except Exception as exc:  # fmpy raises plain Exceptions (missing XML, schema errors)
        text = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise FmuError(f"{key}: {p.name} is not an FMU: {text}") from None


def _check_platform(p: Path, where: str) -> None:
    import fmpy

    found = fmpy.supported_platforms(p)
    if fmpy.platform not in found:
        has = ", ".join(found) or "none"
        raise FmuError(f"{where} has no binary for this platform ({fmpy.platform}; it has: "
                       f"{has})")


def _unit_scale(v: Any, signal: str, want: str | None, definitions: Mapping[str, Any]
                ) -> tuple[float, float] | str:
    """(factor, offset) from the variable's declared unit to the SI unit `want`
    (si = factor * value + offset), or the line that says why it cannot be converted."""
    declared = v.unit if v.unit is not None else getattr(v.declaredType, "unit", None)
    if want is None or declared is None:
        return 1.0, 0.0
    exponents, spellings = SI_UNITS[want]
    d = definitions.get(declared)
    base = getattr(d, "baseUnit", None)
    if base is not None:
        got = tuple(int(getattr(base, b)) for b in _BASE)
        if got == exponents:
            return float(base.factor), float(base.offset)
        dims = " ".join(f"{b}^{e}" for b, e in zip(_BASE, got, strict=True) if e) or "1"
        return (f"variable '{v.name}' (for {signal}) is in '{declared}' ({dims}), not a "
                f"quantity of {want}: idhil cannot convert it")
    if declared in spellings:
        return 1.0, 0.0
    named = NAMED.get(declared)
    if named is not None and named[0] == want:
        return named[1], named[2]
    return (f"variable '{v.name}' (for {signal}) is in '{declared}', which idhil cannot "
            f"convert to {want} (define it in the FMU's UnitDefinitions with a BaseUnit "
            "factor)")


class FmuInstance:
    """One instance of a described FMU, extracted in `unzipdir`."""

    def __init__(self, iface: FmuInterface, unzipdir: str, instance_name: str) -> None:
        self.iface = iface
        self.last_message = ""
        self._started = False
        n_in, n_out = len(iface.inputs), len(iface.outputs)
        self._vr_in = (ctypes.c_uint32 * n_in)(*(p.vr for p in iface.inputs))
        self._vr_out = (ctypes.c_uint32 * n_out)(*(p.vr for p in iface.outputs))
        self._x = (ctypes.c_double * n_in)()
        self._y = (ctypes.c_double * n_out)()
        self._n_in, self._n_out = n_in, n_out
        # Declared units other than SI: the FMU's value = (si - offset) / factor going in,
        # si = factor * value + offset coming out (only where a port needs it).
        self._in_scale = [(p.factor, p.offset) for p in iface.inputs]
        self._out_scale = [(p.factor, p.offset) for p in iface.outputs]
        self._scales_in = any(p.scaled for p in iface.inputs)
        self._scales_out = any(p.scaled for p in iface.outputs)
        self._v3 = iface.fmi_version == "3.0"
        try:
            self._fmu = self._instantiate(unzipdir, instance_name)
        except Exception as exc:  # fmpy and the FMU's own library raise anything
            raise FmuError(f"{iface.key}: {iface.name} cannot be instantiated: "
                           f"{self.why(exc)}") from None
        self._c = self._fmu.component

    def _instantiate(self, unzipdir: str, name: str) -> Any:
        iface = self.iface
        if self._v3:
            from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64

            fmu = FMU3Slave(guid=iface.guid, unzipDirectory=unzipdir,
                            modelIdentifier=iface.model_identifier, instanceName=name)
            fmu.instantiate(logMessage=self._log3)
            self._flags = [fmi3Boolean() for _ in range(3)]
            self._last_t = fmi3Float64()
            return fmu
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        fmu = FMU2Slave(guid=iface.guid, unzipDirectory=unzipdir,
                        modelIdentifier=iface.model_identifier, instanceName=name)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(callbacks))  # formats the FMU's printf-style arguments
        fmu.instantiate(callbacks=callbacks)
        return fmu

    # -- the FMU's log -------------------------------------------------------------------

    def _log2(self, env: Any, instance: bytes, status: int, category: bytes,
              message: bytes) -> None:
        self._note(status, message)

    def _log3(self, env: Any, status: int, category: bytes, message: bytes) -> None:
        self._note(status, message)

    def _note(self, status: int, message: bytes | None) -> None:
        text = " ".join((message or b"").decode("utf-8", "replace").split())
        if status >= 1:
            self.last_message = text[:300]
        # At INFO at most: what ends a step is raised with this message in its one line, and
        # a command that prints one line on bad input must not print a second.
        log.log(logging.DEBUG if status == 0 else logging.INFO, "%s: %s", self.iface.name, text)

    def why(self, exc: BaseException) -> str:
        text = " ".join(str(exc).split()) or type(exc).__name__
        return f"{text}: {self.last_message}" if self.last_message else text

    # -- a run ---------------------------------------------------------------------------

    def start(self, stop_time: float) -> None:
        """Initialise at t = 0 (resetting a previous run first); inputs keep their starts."""
        fmu = self._fmu
        try:
            if self._started:
                fmu.reset()
            if self._v3:
                fmu.enterInitializationMode(startTime=0.0, stopTime=stop_time)
            else:
                fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
                fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        except Exception as exc:
            raise FmuError(f"{self.iface.key}: {self.iface.name} does not initialise: "
                           f"{self.why(exc)}") from None
        self._started = True

    def step(self, x: Sequence[float], t: float, dt: float, final: bool) -> list[float]:
        """Set the inputs, step from t to t + dt, return the outputs. `final`: no state from
        before t will be restored (FMI's noSetFMUStatePriorToCurrentPoint). Inputs and
        outputs in SI, converted to and from the FMU's declared units."""
        if self._scales_in:
            x = [(a - o) / f for a, (f, o) in zip(x, self._in_scale, strict=True)]
        self._x[:] = x
        fmu, c = self._fmu, self._c
        try:
            if self._v3:
                fmu.fmi3SetFloat64(c, self._vr_in, self._n_in, self._x, self._n_in)
                f = self._flags
                fmu.fmi3DoStep(c, t, dt, final, ctypes.byref(f[0]), ctypes.byref(f[1]),
                               ctypes.byref(f[2]), ctypes.byref(self._last_t))
                if f[1].value:
                    raise StepRefused("the FMU asked to terminate")
                fmu.fmi3GetFloat64(c, self._vr_out, self._n_out, self._y, self._n_out)
            else:
                fmu.fmi2SetReal(c, self._vr_in, self._n_in, self._x)
                fmu.fmi2DoStep(c, t, dt, 1 if final else 0)
                fmu.fmi2GetReal(c, self._vr_out, self._n_out, self._y)
        except Exception as exc:
            raise FmuStepFailed(f"{self.iface.key}: {self.iface.name}: doStep failed at "
                                f"t = {t:.3f} s: {self._status(exc)}") from None
        return self._si(self._y[:])

    def _si(self, y: list[float]) -> list[float]:
        if not self._scales_out:
            return y
        return [f * a + o for a, (f, o) in zip(y, self._out_scale, strict=True)]

    def outputs(self) -> list[float]:
        """The outputs as they stand (after initialisation: at t = 0)."""
        fmu, c = self._fmu, self._c
        try:
            if self._v3:
                fmu.fmi3GetFloat64(c, self._vr_out, self._n_out, self._y, self._n_out)
            else:
                fmu.fmi2GetReal(c, self._vr_out, self._n_out, self._y)
        except Exception as exc:
            raise FmuError(f"{self.iface.key}: {self.iface.name}: reading its outputs failed: "
                           f"{self._status(exc)}") from None
        return self._si(self._y[:])

    def _status(self, exc: BaseException) -> str:
        from fmpy.fmi1 import FMICallException

        if isinstance(exc, FMICallException):  # "fmi2DoStep failed with status 2 (discard)."
            label = str(exc).rsplit("(", 1)[-1].rstrip(").")
            text = f"status {label}"
        else:
            text = " ".join(str(exc).split()) or type(exc).__name__
        return f"{text}: {self.last_message}" if self.last_message else text

    # -- the FMU's state (canGetAndSetFMUstate) ----------------------------------------------

    def save(self) -> ctypes.c_void_p:
        """A copy of the FMU's complete state (free it with `free`)."""
        return self._fmu.getFMUState() if self._v3 else self._fmu.getFMUstate()

    def restore(self, state: ctypes.c_void_p) -> None:
        if self._v3:
            self._fmu.setFMUState(state)
        else:
            self._fmu.setFMUstate(state)

    def free(self, state: ctypes.c_void_p) -> None:
        """Free a saved state (never raises: a leak is logged, not fatal)."""
        try:
            if self._v3:
                self._fmu.freeFMUState(state)
            else:
                self._fmu.freeFMUstate(state)
        except Exception as exc:
            log.warning("%s: freeing a saved state failed: %s", self.iface.name, exc)

    def close(self) -> None:
        """Terminate and free the instance (never raises: this runs at exit too)."""
        fmu, self._fmu = self._fmu, None
        if fmu is None:
            return
        try:
            if self._started:
                fmu.terminate()
        except Exception as exc:
            log.warning("%s: terminate failed: %s", self.iface.name, exc)
        try:
            fmu.freeInstance()
        except Exception as exc:
            log.warning("%s: freeInstance failed: %s", self.iface.name, exc)
