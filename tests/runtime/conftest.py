"""FMUs for the tests of the FMU vehicle, built on first use into a session folder.

Each is built by the tool a user would use for a Python model (pythonfmu for FMI 2.0,
pythonfmu3 for FMI 3.0) from the sources in sites/fmus/; see vehicle_core.py there for what
the test vehicle is and why a campaign with it matches the built-in run exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

SOURCES = Path(__file__).parent / "sites" / "fmus"
STATE = {"canGetAndSetFMUstate": True}
# name: (script, variant.json, model options)
VARIANTS = {
    "vehicle2": ("vehicle_fmi2.py", {}, STATE),
    "vehicle3": ("vehicle_fmi3.py", {}, {"canGetAndSetFMUState": True}),
    "stateless2": ("vehicle_fmi2.py", {}, {}),
    "kw2": ("vehicle_fmi2.py", {"units": {"P_gen": "kW"}}, STATE),
    "feet2": ("vehicle_fmi2.py", {"units": {"v": "ft/s"}}, STATE),
    # km/h, kW and % defined with their factors, kph named only: idhil converts them all
    "scaled2": ("vehicle_fmi2.py", {"units": {
        "P_gen": "kW", "P_batt": "kW", "P_eng_dmd": "kW", "P_batt_des": "kW", "SOC": "%",
        "v_ref": "km/h", "v": "kph"}}, STATE),
    # three units no factor converts: all named in one refusal
    "badunits2": ("vehicle_fmi2.py", {"units": {"v": "ft/s", "P_batt": "A", "SOC": "K"}},
                  STATE),
    "nobrake2": ("vehicle_fmi2.py", {"drop": ["F_brake"]}, STATE),
    "fails2": ("vehicle_fmi2.py", {"fail_at_step": 0}, STATE),
    "fails_later2": ("vehicle_fmi2.py", {"fail_at_step": 300}, STATE),
    "fails_soon2": ("vehicle_fmi2.py", {"fail_at_step": 20}, STATE),
    "decay_me3": ("decay_me3.py", {}, {}),
}


class FmuShop:
    """Builds each variant once, when a test first asks for it."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.built: dict[str, Path] = {}

    def __getitem__(self, name: str) -> Path:
        if name not in self.built:
            self.built[name] = self._build(name, *VARIANTS[name])
        return self.built[name]

    def _build(self, name: str, script: str, variant: dict, options: dict) -> Path:
        src = self.root / f"{name}-src"
        src.mkdir()
        (src / "variant.json").write_text(json.dumps(variant))
        if script.endswith("3.py"):
            from pythonfmu3 import FmuBuilder
        else:
            from pythonfmu import FmuBuilder
        project = [src / "variant.json"]
        if script.startswith("vehicle"):
            project.append(SOURCES / "vehicle_core.py")
        # Into a folder of its own: the file is named after the model.
        return Path(FmuBuilder.build_FMU(SOURCES / script, dest=self.root / name,
                                         project_files=project, **options))


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> FmuShop:
    return FmuShop(tmp_path_factory.mktemp("fmus"))
