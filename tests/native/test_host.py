"""Every native FMU standalone in a C host (c/host/fob_host.c): no Python in that process.

The host dlopens the FMU's binary from the unpacked FMU, instantiates it with a logger callback,
initialises, steps N times with inputs from a file and prints the outputs as CSV (%.17g, read
back exactly). Checks: the process maps no libpython (the host prints /proc/self/maps matches), the
outputs equal the ctypes harness's (same kernel: exact), RSS per instantiate/step/free cycle, and
one FMU under valgrind (slow).
"""

import math
import shutil
import subprocess
import zipfile

import numpy as np
import pytest

from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.native import toolchain
from fobiped_fmu.native.build import buildable_models
from fobiped_fmu.native.harness import NativeCore

from .conftest import built_fmu

MODELS = buildable_models(FMU_NAMES)
H = 1e-3
STEPS = 300
_T = {"Real": "R", "Integer": "I", "Boolean": "B"}


@pytest.fixture(scope="session")
def host(tmp_path_factory):
    """The compiled C host (cc -std=c99 -Wall -Wextra -pedantic: warnings fail the test)."""
    out = tmp_path_factory.mktemp("host") / "fob_host"
    cc = toolchain.find_compiler()
    src = toolchain.C_DIR / "host" / "fob_host.c"
    proc = subprocess.run(cc.split() + ["-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-pedantic",
                                        f"-I{toolchain.C_DIR / 'fmi2'}", str(src), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr
    return out


def _unpack(fmu, dest):
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    return dest


def _plan(md, unpacked, model, tmp, steps=STEPS, extra=()):
    lines = [f"so {unpacked / 'binaries' / 'linux64' / (model + '.so')}", f"guid {md.guid}", f"name {model}",
             f"steps {steps}", f"h {H!r}", "t0 0.0", *extra]
    ins = [v for v in md.modelVariables if v.causality == "input"]
    outs = [v for v in md.modelVariables if v.causality == "output"]
    lines += [f"in {v.valueReference} {_T[v.type]}" for v in ins]
    lines += [f"out {v.valueReference} {_T[v.type]} {v.name}" for v in outs]
    plan = tmp / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")
    # inputs: start value + a small wiggle on the Real inputs, Integer/Boolean inputs held
    rows = []
    for k in range(steps):
        row = []
        for j, v in enumerate(ins):
            start = float(v.start or 0.0)
            row.append(repr(start + 1e-3 * math.sin(0.37 * k + j)) if v.type == "Real" else str(int(start)))
        rows.append(" ".join(row))
    inputs = tmp / "inputs.txt"
    inputs.write_text("\n".join(rows) + "\n")
    return plan, inputs, ins, outs


def _run(cmd, timeout=300):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("model", MODELS)
def test_standalone_host_no_python_same_outputs(native_reports, host, tmp_path, model):
    from fmpy import read_model_description
    fmu = built_fmu(native_reports, model)
    md = read_model_description(str(fmu))
    unpacked = _unpack(fmu, tmp_path / "fmu")
    plan, inputs, ins, outs = _plan(md, unpacked, model, tmp_path, extra=["maps"])
    proc = _run([host, plan, inputs])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "LIBPYTHON_MAPPED 0" in proc.stderr, proc.stderr[-3000:]
    assert "MAPS:" not in proc.stderr
    ldd = _run(["ldd", unpacked / "binaries" / "linux64" / f"{model}.so"])
    assert "python" not in ldd.stdout.lower(), ldd.stdout
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == "time," + ",".join(v.name for v in outs)
    rows = [[float(x) for x in line.split(",")] for line in lines[1:]]
    assert len(rows) == STEPS + 1
    # the same kernel through the ctypes harness, with the same inputs
    core = NativeCore(model)
    by_name = {v.name: v for v in ins}
    in_rows = [line.split() for line in inputs.read_text().splitlines()]

    def port_inputs(k):
        vals = ({v.name: float(v.start or 0.0) for v in ins} if k < 0 else
                {v.name: float(x) for v, x in zip(ins, in_rows[k])})
        out = {}
        for p in core.input_ports():
            names = p.element_names()
            arr = [vals[n] if by_name[n].type == "Real" else int(vals[n]) for n in names]
            out[p.name] = np.array(arr) if p.size else arr[0]
        return out

    def flat(o):
        res = []
        for p in core.output_ports():
            res.extend(float(x) for x in np.ravel(o[p.name]).tolist())
        return res

    # t0 row: the initial outputs, from the start inputs (the inputs file starts at step 0)
    if core.sampled:
        blob = core.get_state()
        first = flat(core.step(0.0, H, port_inputs(-1) if ins else {}))
        core.set_state(blob)
    else:
        first = flat(core.outputs)
    assert rows[0][1:] == first
    t = 0.0
    for k in range(STEPS):
        out = flat(core.step(t, H, port_inputs(k) if ins else {}))
        t = (k + 1) * H
        assert rows[k + 1][0] == t
        assert rows[k + 1][1:] == out, (model, k)


@pytest.mark.slow
def test_host_rss_per_cycle(native_reports, host, tmp_path):
    """10 000 instantiate / init / 10 steps / free cycles in the C host (no Python): RSS growth
    per cycle. Goal <= 0.1 kB; asserted < 0.1 kB here (no interpreter noise in this process)."""
    from fmpy import read_model_description
    results = {}
    for model in ("Delay2", "Fopid2", "TwoLinkWalker"):
        r = native_reports[model]
        if r.skipped or r.problems:
            continue
        md = read_model_description(str(r.path))
        d = tmp_path / model
        d.mkdir()
        unpacked = _unpack(r.path, d / "fmu")
        plan, inputs, *_ = _plan(md, unpacked, model, d, steps=1, extra=["cycles 10000"])
        proc = _run([host, plan, inputs], timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        line = next(x for x in proc.stderr.splitlines() if x.startswith("RSS_PER_CYCLE_KB"))
        results[model] = float(line.split()[1])
    print("\nRSS growth per cycle in the C host (kB):", results)
    assert "Delay2" in results
    assert all(v < 0.1 for v in results.values()), results


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
@pytest.mark.parametrize("model", ["Delay2", "Fopid2", "TwoLinkWalker"])
def test_host_under_valgrind(native_reports, host, tmp_path, model):
    from fmpy import read_model_description
    fmu = built_fmu(native_reports, model)
    md = read_model_description(str(fmu))
    unpacked = _unpack(fmu, tmp_path / "fmu")
    plan, inputs, *_ = _plan(md, unpacked, model, tmp_path, steps=200, extra=["cycles 20"])
    proc = _run(["valgrind", "--error-exitcode=1", "--leak-check=full", "--errors-for-leak-kinds=definite",
                 host, plan, inputs], timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "ERROR SUMMARY: 0 errors" in proc.stderr, proc.stderr[-4000:]
