"""Every recorded signal's unit and meaning: the one table the recorders (coupling.npz, the
sites' MCAP schemas) and the exporters (`records.export`) read.

Units are SI, as the sites compute them (W, m/s, rad/s, N m, A, V, kg/s); `-` marks a
dimensionless quantity (a fraction, an index, a flag). The only non-SI figures are the
coupling fields recorded in the unit of their name: `delay_ms` (ms) and `age` (steps).
Spelling: SI style, a space between the factors (`N m`, `N m/s`), in every record, export,
DBC and page (docs/decisions.md, 2026-12-21).

Enumerations and flags (`STATES`) carry the text of each value, which the exporters turn into
value-to-text conversions (MDF) and dictionary columns (Parquet).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

DIMENSIONLESS = "-"


@dataclass(frozen=True)
class SignalInfo:
    unit: str
    description: str
    states: Mapping[int, str] | None = None  # an enumeration's or a flag's value -> text


def _table(rows: Mapping[str, tuple[str, str]]) -> dict[str, SignalInfo]:
    return {name: SignalInfo(unit, text) for name, (unit, text) in rows.items()}


# Site signals by name (runtime/sites/*.py: outputs, derived signals, inputs). A name means the
# same quantity at every site that records it (P_gen at the vehicle is the received instance).
SIGNALS: dict[str, SignalInfo] = _table({
    "t": ("s", "time since the run's first step, k dt"),
    # vehicle
    "P_eng_dmd": ("W", "engine/generator electrical power demand (FDPD P_dmd3)"),
    "P_batt_des": ("W", "desired battery pack power, + discharge (P_dmd0 - P_gen)"),
    "P_batt_des_forecast": ("W", "the vehicle's forecast of the P_batt_des it sends a horizon "
                            "ahead (sent along P_batt_des)"),
    "v": ("m/s", "vehicle speed"),
    "v_ref": ("m/s", "drive cycle speed"),
    "u_driver": (DIMENSIONLESS, "driver command, -1 full brake to +1 full throttle"),
    "T_motor": ("N m", "traction motor torque delivered"),
    "P_bus": ("W", "DC bus power delivered to the traction motor (P_gen + P_batt received)"),
    "P_dmd0": ("W", "traction motor electrical power demand"),
    "mode": (DIMENSIONLESS, "PMS mode: 0 EV, 1 HEV, 2 PV (battery at its power limit)"),
    "F_brake": ("N", "friction brake force"),
    "heat_index": (DIMENSIONLESS, "traction motor heat index alpha (eq. 12), 0 cold to 1 hot"),
    "distance": ("m", "distance travelled"),
    "w_motor": ("rad/s", "traction motor speed"),
    "F_prop": ("N", "propulsion force at the wheels"),
    "P_motor_loss": ("W", "traction motor loss"),
    # engine
    "P_gen": ("W", "generator electrical output power"),
    "w_engine": ("rad/s", "engine/generator shaft speed"),
    "T_engine": ("N m", "engine brake torque"),
    "w_set": ("rad/s", "dynamometer speed set point"),
    "T_cmd": ("N m", "engine torque command"),
    "T_shaft": ("N m", "torque at the shaft flange between engine and dynamometer"),
    "T_dyno": ("N m", "dynamometer torque, + absorbing"),
    "w_meas": ("rad/s", "shaft speed as the test bed reported it"),
    "T_meas": ("N m", "flange torque as the test bed reported it"),
    "fuel_rate": ("kg/s", "fuel mass flow (Willans fuel map)"),
    "P_gen_loss": ("W", "generator loss"),
    # battery
    "P_batt": ("W", "battery pack power delivered, + discharge"),
    "SOC": (DIMENSIONLESS, "state of charge, fraction of capacity"),
    "I_cell": ("A", "cell current, + discharge"),
    "V_cell": ("V", "cell terminal voltage"),
    "I_cell_cmd": ("A", "cell current the pack power asks for, before the limits"),
    "clamped": (DIMENSIONLESS, "1 where the cell current was clamped to the limits"),
    "V_cell_meas": ("V", "cell voltage measured by the cycler"),
    "I_cell_meas": ("A", "cell current measured by the cycler, + discharge"),
    "V_pack": ("V", "pack voltage"),
    "I_pack": ("A", "pack current, + discharge"),
    "OCV": ("V", "cell open-circuit voltage at the SOC"),
    "P_batt_loss": ("W", "pack heat loss in R0 and the RC resistors"),
})
_RC_BRANCH = re.compile(r"V_rc(\d+)")

# The enumerations and flags among the signals: every value each takes, with its text. The
# codes run 0..n-1, so a Parquet dictionary's index is the recorded value itself.
STATES: dict[str, dict[int, str]] = {
    "mode": {0: "EV", 1: "HEV", 2: "PV"},
    "clamped": {0: "within limits", 1: "clamped"},
}
FIELD_STATES: dict[str, dict[int, str]] = {"lost": {0: "arrived", 1: "lost"}}

# What coupling.npz records per coupling signal; sender, receiver and correction are in the
# signal's own unit.
COUPLING_FIELDS: dict[str, SignalInfo] = {
    "sender": SignalInfo("", "c_sender(k): the sender instance, as computed and sent"),
    "receiver": SignalInfo("", "c_receiver(k): the receiver instance, as applied"),
    "correction": SignalInfo("", "u(k): the ILC feedforward added at the receiver"),
    "age": SignalInfo("steps", "steps between k and the step of the sample held at k"),
    "delay_ms": SignalInfo("ms", "one-way delay of the sample sent at k (NaN: lost)"),
    "lost": SignalInfo(DIMENSIONLESS, "1 where the sample sent at k did not arrive"),
}
_SIGNAL_UNIT_FIELDS = frozenset({"sender", "receiver", "correction"})


def lookup(name: str) -> SignalInfo | None:
    """A site signal's unit and meaning (None for a name the table does not know)."""
    info = SIGNALS.get(name)
    if info is not None:
        return SignalInfo(info.unit, info.description, STATES.get(name))
    m = _RC_BRANCH.fullmatch(name)
    if m:
        return SignalInfo("V", f"voltage across RC branch {m.group(1)} of the cell")
    return None


def coupling_field(signal: str, fld: str) -> SignalInfo:
    """Unit and meaning of one recorded field of a coupling signal (`P_batt/age`, ...)."""
    base = COUPLING_FIELDS.get(fld, SignalInfo("", fld))
    if fld in _SIGNAL_UNIT_FIELDS:
        sig = lookup(signal)
        return SignalInfo(sig.unit if sig else "", f"{signal} {base.description}",
                          sig.states if sig else None)
    return SignalInfo(base.unit, f"{signal} {base.description}", FIELD_STATES.get(fld))


def states_of(name: str) -> Mapping[int, str] | None:
    """The value-to-text table of a recorded name: a site signal (`mode`) or a coupling
    field (`P_batt/lost`); None for a continuous quantity."""
    sig, _, fld = name.partition("/")
    if fld:
        return coupling_field(sig, fld).states
    info = lookup(name)
    return info.states if info is not None else None
