"""Architecture rules of DESIGN §1 and STYLE.md, checked on the source.

* The core modules (dynamics, sensors, estimator, twin, MPSP, ...) are numbers in, numbers
  out: they import no pymavlink, socket or time.
* The flight computer (``onboard``) never imports the plant's truth: faults, hidden effects,
  sensors, actuators, the plant or its process.
* Layers: ``hil`` and ``onboard`` import neither the ground station nor the ``hfv`` command;
  ``ground`` (its post-flight analysis included) does not import ``hfv``; nothing installed
  imports the workshop ``tools/`` (benchmarks, calibration), which is not installed.
* The post-flight analysis (``ground.analysis``) reads logs: it opens no socket and runs no
  process.
"""

import ast
import re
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


#: For each installed package, the top-level packages it must not import.
LAYERS = {"hil": {"onboard", "ground", "hfv", "tools"},
          "onboard": {"ground", "hfv", "tools"},
          "ground": {"hfv", "tools"},
          "hfv": {"tools"}}


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_each_package_imports_only_the_layers_below_it(package):
    offenders = {}
    for path in (ROOT / package).rglob("*.py"):
        bad = {n for n in _imports(path) if n.split(".")[0] in LAYERS[package]}
        if bad:
            offenders[str(path.relative_to(ROOT))] = bad
    assert not offenders


def test_the_analysis_opens_no_link():
    for path in (ROOT / "ground" / "analysis").rglob("*.py"):
        imported = {name.split(".")[0] for name in _imports(path)}
        assert not imported & {"socket", "selectors", "subprocess"}, path


def test_what_hfv_runs_is_installed_and_the_workshop_is_not():
    """Every package directory with code is installed (pyproject's packages), ``tools`` is
    not, and the ``hfv`` script and every child ``hfv run`` starts are installed modules."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = set(project["tool"]["setuptools"]["packages"])
    found = {str(p.parent.relative_to(ROOT)).replace("/", ".")
             for p in ROOT.glob("*/**/__init__.py")
             if p.parts[len(ROOT.parts)] in LAYERS}
    assert found <= packages and "tools" not in packages
    script = project["project"]["scripts"]["hfv"]
    assert script.split(".")[0] in packages
    launched = re.findall(r'child_command\("([\w.]+)"\)', "".join(
        p.read_text() for pkg in LAYERS for p in (ROOT / pkg).rglob("*.py")))
    assert launched and all(m.rsplit(".", 1)[0] in packages for m in launched), launched


def test_the_rule_itself_catches_an_offender(tmp_path):
    fake = tmp_path / "x.py"
    fake.write_text("from hil.effects import HiddenEffects\nimport time\n")
    found = _imports(fake)
    assert "hil.effects" in found and "time" in found
