"""The built-in vehicle (idhil.runtime.sites.vehicle) behind an FMU's interface, for tests.

Each doStep is one call of the built-in step function with the default config's parameters,
taking this step's P_gen, P_batt, SOC and v_ref and showing its eleven outputs; the FMU's
state is the built-in state value itself (the step returns a new one and never changes the
old, so saving and restoring hands the same value back). A campaign with this FMU therefore
matches the built-in run exactly: the values cross the FMI interface as doubles unchanged.

`resources/variant.json` makes the variants the error tests need: "fail_at_step" (doStep
fails from that step on), "units" (signal -> unit declared instead of the SI one, e.g. "kW"
defined as 1000 W; the FMU then computes in that unit: its values are the SI ones divided by
the unit's factor), "drop" (variables the FMU leaves out).
"""

import copy
import json
from pathlib import Path

from idhil.runtime.config import schema
from idhil.runtime.sites.case_study import build
from idhil.runtime.sites.fmu_vehicle import UNITS
from idhil.runtime.sites.vehicle import OUTPUTS

INPUTS = ("P_gen", "P_batt", "SOC", "v_ref")
# Base-unit exponents (kg, m, s) and factor of each unit an FMU variant may declare; None: a
# unit defined by its name alone (FMI allows a <Unit> without <BaseUnit>).
DEFINITIONS = {
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0), "kW": ({"kg": 1, "m": 2, "s": -3}, 1000.0),
    "m/s": ({"m": 1, "s": -1}, 1.0), "N.m": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0), "m": ({"m": 1}, 1.0), "1": ({}, 1.0),
    "km/h": ({"m": 1, "s": -1}, 1 / 3.6), "%": ({}, 0.01), "A": ({"A": 1}, 1.0),
    "K": ({"K": 1}, 1.0),
    "ft/s": (None, 1.0), "kph": (None, 1 / 3.6),  # named only: no BaseUnit
}
_BUILTIN = {}


def builtin_vehicle():
    """The default config's vehicle site, fed one cycle sample per step (built once)."""
    if "site" not in _BUILTIN:
        # it sees the cycle a sample at a time: no forecast (that needs the cycle ahead)
        cfg = schema.parse({"ilc": {"predictor": "none"}})
        site = copy.copy(build(cfg).site("vehicle"))
        site.v_ref = [0.0]
        _BUILTIN["site"] = site
        _BUILTIN["soc0"] = cfg.battery.soc0
    return _BUILTIN["site"]


class VehicleCore:
    def __init__(self, resources):
        path = Path(resources) / "variant.json" if resources else None
        self.variant = json.loads(path.read_text()) if path and path.is_file() else {}
        self.site = copy.copy(builtin_vehicle())
        self.site.v_ref = [0.0]
        self.values = {n: 0.0 for n in (*INPUTS, *OUTPUTS)}
        self.values["SOC"] = _BUILTIN["soc0"]
        self.state = self.site.initial_state()
        self.k = 0
        self.fail_at = self.variant.get("fail_at_step", -1)
        # The FMU's value of a signal in a declared non-SI unit: the SI value / factor.
        self.factor = {n: DEFINITIONS[u][1] for n, u in self.variant.get("units", {}).items()}
        self.values["SOC"] /= self.factor.get("SOC", 1.0)

    def variables(self):
        """(name, causality, unit) of every variable this variant has."""
        units = {**UNITS, **self.variant.get("units", {})}
        drop = set(self.variant.get("drop", ()))
        return [(n, "input" if n in INPUTS else "output", units[n])
                for n in (*INPUTS, *OUTPUTS) if n not in drop]

    def units(self):
        return sorted({unit for _, _, unit in self.variables()})

    def do_step(self):
        if 0 <= self.fail_at <= self.k:
            return False
        v = self.values
        si = {n: v[n] * self.factor.get(n, 1.0) for n in INPUTS}
        self.site.v_ref[0] = si["v_ref"]
        if self.k == 0:  # the built-in vehicle starts at the cycle's first speed
            self.state = self.site.initial_state()
        self.state, out = self.site.step(self.state, 0, (si["P_gen"], si["P_batt"], si["SOC"]))
        v.update((n, y / self.factor.get(n, 1.0)) for n, y in zip(OUTPUTS, out, strict=True))
        self.k += 1
        return True

    def save(self):
        return {"state": self.state, "k": self.k, "values": dict(self.values)}

    def restore(self, saved):
        self.state, self.k = saved["state"], saved["k"]
        self.values.update(saved["values"])
