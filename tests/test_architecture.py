"""Architecture rules of DESIGN §1 and STYLE.md, checked on the source.

* The core modules (dynamics, sensors, estimator, twin, MPSP, ...) are numbers in, numbers
  out: they import no pymavlink, socket or time.
* The flight computer (``onboard``) never imports the plant's truth: faults, hidden effects,
  sensors, actuators, the plant or its process.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CORE = [
    "hil/units.py", "hil/parameters.py", "hil/state.py", "hil/atmosphere.py",
    "hil/aerodynamics.py", "hil/propulsion.py", "hil/dynamics.py", "hil/integrator.py",
    "hil/trim.py", "hil/actuators.py", "hil/sensors.py", "hil/faults.py", "hil/effects.py",
    "hil/plant.py", "hil/scenario.py", "hil/measurements.py", "hil/mission.py",
    "hil/evaluation.py", "hil/arguments.py",
]
EDGE_ONLY = {"pymavlink", "socket", "time", "selectors"}
PLANT_TRUTH = {"hil.effects", "hil.faults", "hil.sensors", "hil.actuators", "hil.plant",
               "hil.plant_process"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("module", CORE + sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "onboard").glob("*.py")
    if p.name not in ("process.py", "__main__.py", "telemetry.py")))
def test_core_modules_import_no_edge(module):
    imported = {name.split(".")[0] for name in _imports(ROOT / module)}
    assert not imported & EDGE_ONLY, f"{module} imports {imported & EDGE_ONLY}"


def test_onboard_never_imports_plant_truth():
    offenders = {}
    for path in (ROOT / "onboard").rglob("*.py"):
        bad = {n for n in _imports(path) if any(n == t or n.startswith(t + ".")
                                                for t in PLANT_TRUTH)}
        if bad:
            offenders[str(path.relative_to(ROOT))] = bad
    assert not offenders


def test_the_rule_itself_catches_an_offender(tmp_path):
    fake = tmp_path / "x.py"
    fake.write_text("from hil.effects import HiddenEffects\nimport time\n")
    found = _imports(fake)
    assert "hil.effects" in found and "time" in found
