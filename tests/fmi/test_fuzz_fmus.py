"""Seeded fuzz of the pythonfmu co-simulation FMUs (issue 26): random values (+-1e300, NaN, +-inf,
non-whole and out-of-range Integers through setReal, wrong-type calls) on every input and tunable
parameter, random step sizes and FMU states, in random orders (tests/fmi/fmu_fuzz_probe.py), each
FMU in its own subprocess with a timeout. Asserted: no crash, no hang, no Python traceback on
stderr, no OK step with a non-finite output, every refusal logged by the FMU as one line, and a step
succeeds as soon as the host sets valid values again.

Default tier: three FMUs (a controller, an inner loop, a plant), 15 cases each; slow tier: every
co-simulation FMU, 60 cases. The counts are printed (``pytest -s``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fobiped_fmu.blocks.catalogue import all_fmus

PROBE = Path(__file__).with_name("fmu_fuzz_probe.py")
CS_FMUS = [name for name, _, _, iface in all_fmus("cs")]
DEFAULT = ["Fopid2", "FsmcTwoLink", "TwoLinkWalker"]
ZERO = ("nonfinite_ok_output", "refused_without_log", "multiline_log", "other_exception", "stuck")


def fuzz(fmu_dir, name: str, seed: int, cases: int, timeout: float) -> dict:
    try:
        proc = subprocess.run([sys.executable, str(PROBE), "fuzz", str(fmu_dir / f"{name}.fmu"), str(seed), str(cases)],
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{name}: the fuzz hung (no end within {timeout} s)")
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0 and lines and lines[-1].startswith("counts "), \
        f"{name}: crashed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, f"{name}: a Python traceback on stderr:\n{proc.stderr[-3000:]}"
    counts = json.loads(lines[-1][len("counts "):])
    anomalies = [ln for ln in lines if ln.startswith("anomaly ")]
    print(f"{name} (seed {seed}): {counts}")
    assert {k: counts[k] for k in ZERO} == dict.fromkeys(ZERO, 0), (name, anomalies)
    # the fuzz reached the interesting paths: refused steps, refused sets, steps that ran, recoveries
    assert counts["steps_ok"] >= cases and counts["discard"] >= 1 and counts["fatal"] >= 1, counts
    assert counts["recoveries"] >= 1, counts
    return counts


def _report(total: dict, names) -> None:
    print(f"fuzz over {len(names)} FMUs: {total}")


@pytest.mark.parametrize("name", DEFAULT)
def test_fuzz_three_fmus(fmu_dir, name):
    fuzz(fmu_dir, name, seed=26, cases=15, timeout=120)


@pytest.mark.slow
def test_fuzz_every_cs_fmu(fmu_dir):
    total: dict = {}
    for i, name in enumerate(CS_FMUS):
        for k, v in fuzz(fmu_dir, name, seed=1000 + i, cases=60, timeout=600).items():
            total[k] = total.get(k, 0) + v
    _report(total, CS_FMUS)
