"""The DBC files shipped in bridges/dbc/, read by cantools as a CAN tool reads them: every
message states its cycle time (`GenMsgCycleTime`, ms) and every torque is spelled `N m`, as
in the records and exports."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

DBC_DIR = Path(__file__).resolve().parents[3] / "bridges" / "dbc"
FILES = sorted(DBC_DIR.glob("*.dbc"))


def test_the_package_ships_the_dyno_and_the_cycler_dbc():
    assert [p.name for p in FILES] == ["cycler.dbc", "dyno.dbc"]


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_every_message_states_its_10_ms_cycle_time(path):
    db = cantools.database.load_file(path)
    assert db.messages
    for m in db.messages:
        assert m.cycle_time == 10, m.name
        assert m.dbc.attributes["GenMsgCycleTime"].value == 10, m.name
    assert db.dbc.attribute_definitions["GenMsgCycleTime"].default_value == 0


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_units_are_spelled_as_in_the_records(path):
    db = cantools.database.load_file(path)
    units = {s.unit for m in db.messages for s in m.signals if s.unit}
    assert not units & {"Nm", "N.m", "N*m"}
    if path.name == "dyno.dbc":
        torques = {s.unit for m in db.messages for s in m.signals if "Torque" in s.name}
        assert torques == {"N m"}
