"""A newcomer's first hour (issue 13 §5): what a user meets before reading the code.

A ``hfv run`` started in a folder of one's own, the model files of the README from a wheel,
``--version`` and help texts, a port already in use, a flight that diverges.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: ``hfv`` as a user runs it: ``-P`` keeps the test's own folder off the launcher's path, as
#: the console script's does (its first entry is the venv's bin folder, not the cwd).
HFV = [sys.executable, "-P", "-m", "tools.cli"]

SHORT = """
name = "short"
seed = 2
duration_s = 0.5
"""


def _hfv(*args: str, cwd: Path | None = None, timeout: float = 600.0,
         check: bool = False) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return subprocess.run([*HFV, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=check)


# --------------------------------------------------------------------------- §5.1 shadowing

@pytest.mark.loopback
@pytest.mark.slow
def test_hfv_run_from_a_folder_with_its_own_ground_package_still_flies(tmp_path):
    # a user's own packages named like ours, in the folder where hfv run is started
    for name in ("ground", "hil", "onboard"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(
            f"raise SystemExit('the user own {name} package was run')\n")
        (tmp_path / name / "__main__.py").write_text("raise SystemExit(9)\n")
    (tmp_path / "short.toml").write_text(SHORT)
    done = _hfv("run", "short.toml", "--out", "flight", "--duration", "0.5", "--controller",
                "nominal-mpsp", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    plant = json.loads((tmp_path / "flight" / "nominal-mpsp.plant.json").read_text())
    assert plant["sim_time_s"] == pytest.approx(0.5)
    assert "own" not in done.stderr
