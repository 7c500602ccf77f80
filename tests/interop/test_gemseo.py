"""gemseo-fmu loads and steps every co-simulation FMU, unpatched, both kinds (issue 25).

gemseo-fmu 3.1 pins fmpy <= 0.3.19, so it gets its own venv beside the project (made here with
``python3 -m venv`` and ``pip install gemseo-fmu``; ``$FOBIPED_GEMSEO_PYTHON`` names the python
of an existing one). Its FMI 2.0 branch (``disciplines/base_fmu_discipline.py``) maps every input,
parameter and output to a ``RealVariable`` (fmi2SetReal/fmi2GetReal) and converts every start value
of them with ``float()``: before issue 25 it refused the five FMUs with a Boolean or String start
value (both plants: ``fallen``/``friction_violation`` start "false"; both FSMCs: ``use_estimate``
"true"; RabbitGait: ``gait_file`` ""). The pythonfmu FMUs need the project importable in that venv
(PYTHONPATH); the native ones nothing.

Each kind runs all 17 FMUs through ``DoStepFMUDiscipline`` (1 ms steps, 100 executions) in one
child process of that venv; the test asserts that every FMU loads, steps to t = 0.1 s with finite
outputs, that the walker moves, and that both kinds give the same outputs (bit for bit but the
two-link gait's, 1e-13 relative; tests/native). Slow: the venv install takes minutes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fobiped_fmu.fmi.table import FMU_NAMES

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
STEPS = 100
H = 1e-3

#: run in the gemseo-fmu venv: argv folder, steps; prints {name: result} as JSON
PROBE = r"""
import json, sys
from pathlib import Path
import numpy as np
from gemseo_fmu.disciplines.do_step_fmu_discipline import DoStepFMUDiscipline

folder, steps, h = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
out = {}
for name in sys.argv[4].split(","):
    try:
        d = DoStepFMUDiscipline(folder / f"{name}.fmu", initial_time=0.0, final_time=1.0, time_step=h,
                                fmu_instance_directory=str(folder / "gemseo-instances" / name))
        names = sorted(n for n in d.io.output_grammar.names if n != "time")
        first = None
        for k in range(steps):
            d.execute()
            if first is None:
                first = {n: np.asarray(d.io.data[n], dtype=float).ravel().tolist() for n in names}
        last = {n: np.asarray(d.io.data[n], dtype=float).ravel().tolist() for n in names}
        t = float(getattr(d, "_BaseFMUDiscipline__time_manager").current)
        out[name] = {"ok": True, "time": t, "first": first, "last": last}
    except Exception as exc:
        out[name] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"[:500]}
print("GEMSEO-RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def gemseo_python(tmp_path_factory):
    """The python of a venv with gemseo-fmu (skip, with pip's last lines, when it cannot be made)."""
    given = os.environ.get("FOBIPED_GEMSEO_PYTHON")
    if given:
        return given
    venv = tmp_path_factory.mktemp("gemseo") / "venv"
    try:
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True, timeout=300)
        proc = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "gemseo-fmu"],
                              capture_output=True, text=True, timeout=1800)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"no venv with gemseo-fmu: {exc}")
    if proc.returncode != 0:
        tail = " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-3:])
        pytest.skip(f"pip install gemseo-fmu failed ({proc.returncode}): {tail}")
    return str(venv / "bin" / "python")


@pytest.fixture(scope="module")
def native_dir(tmp_path_factory):
    """The native FMUs (build_fmus.py --fmus native), or skip when no C compiler builds them."""
    dest = tmp_path_factory.mktemp("gemseo-fmus")
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(dest), "--fmus", "native"],
                          capture_output=True, text=True, cwd=REPO, timeout=900)
    if proc.returncode != 0 or not all((dest / "native" / f"{n}.fmu").is_file() for n in FMU_NAMES):
        pytest.skip(f"native FMUs not built: {(proc.stdout + proc.stderr)[-500:]}")
    return dest / "native"


def _probe(python: str, folder: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))   # the pythonfmu FMUs import the project
    env.pop("PYTHONHOME", None)
    proc = subprocess.run([python, "-c", PROBE, str(folder), str(STEPS), repr(H), ",".join(FMU_NAMES)],
                          capture_output=True, text=True, timeout=1800, env=env)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("GEMSEO-RESULT ")]
    assert lines, f"gemseo probe failed ({proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(lines[-1][len("GEMSEO-RESULT "):])


def _check_all_step(res: dict) -> None:
    failed = {n: r["error"] for n, r in res.items() if not r["ok"]}
    assert not failed, failed
    assert sorted(res) == sorted(FMU_NAMES)   # all 17 co-simulation FMUs
    for name, r in res.items():
        assert abs(r["time"] - STEPS * H) < 1e-12, (name, r["time"])   # 100 steps of 1 ms taken
        assert all(all(map(lambda x: x == x and abs(x) != float("inf"), v)) for v in r["last"].values()), name
    # the walker (torque held at its input's start value) moves
    walker = res["TwoLinkWalker"]
    assert walker["last"]["q[1]"] != walker["first"]["q[1]"]


def test_gemseo_steps_every_fmu_both_kinds_the_same(gemseo_python, fmu_dir, native_dir):
    py = _probe(gemseo_python, fmu_dir)
    _check_all_step(py)
    nat = _probe(gemseo_python, native_dir)
    _check_all_step(nat)
    # port for port the same FMU: gemseo reads the same outputs from both kinds, bit for bit,
    # except the two-link gait, whose C kernel solves its boundary conditions with its own LU
    # (1e-13 relative, measured ~2e-15: tests/native/test_gaits_native.py, TWO_LINK_REL)
    for name in FMU_NAMES:
        if name == "TwoLinkGait":
            for port, a in py[name]["last"].items():
                b = nat[name]["last"][port]
                assert all(abs(x - y) <= 1e-13 * max(1.0, abs(x)) for x, y in zip(a, b)), (port, a, b)
        else:
            assert py[name]["last"] == nat[name]["last"], name
