"""Issue 26 items 2, 3 and 4 replayed on the pythonfmu co-simulation FMUs (through fmpy).

2. FMUs answered nonsense with OK: FsmcTwoLink with p[1] = 1e300 (tau = NaN, OK), the adaptive
   estimator OK for steps and then NaN, impact_count = 1e300 through setReal accepted and a later
   fmi2GetInteger raising SystemError in the host.
3. TwoLinkWalker accepted substep = 1e-12 and never returned from doStep.
4. An FMU stayed broken: a tunable parameter set to NaN after initialisation was accepted, the next
   doStep was Discard and every later one too, even after a valid value (Fopid2/4, FsmcTwoLink/
   Rabbit, Pid2); the same after an input that overflowed.

Now every value is checked against its range (docs/ranges.md) where it enters, every output after
each step, and a refused step leaves the instance exactly as it was. "Exactly" is checked against a
twin instance of the same FMU that never saw the bad value: after the host sets valid values again,
both give the same outputs bit for bit.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from test_fmus import DISCARD, ERROR, FATAL, Host, signal, unzipped  # noqa: F401  (unzipped: a fixture)
from fobiped_fmu.fmi.build import build_fmu, validate

PROBE = Path(__file__).with_name("fmu_fuzz_probe.py")
H = 1e-3


def _errors(host, since: int = 0) -> list[str]:
    return [m for s, _, m in host.logs[since:] if s == ERROR]


class Twins:
    """Two instances of one FMU driven with the same valid inputs: ``a`` also gets the bad values."""

    def __init__(self, fmu_dir, unzipped, name):
        self.a = Host(fmu_dir / f"{name}.fmu", "a", unzipped[name])
        self.b = Host(fmu_dir / f"{name}.fmu", "b", unzipped[name])
        # fmpy's logger proxy calls the last logger registered (b's) for every instance: one list,
        # the FMUs' lines name their instance ("FsmcTwoLink (a) ...")
        self.b.logs = self.a.logs
        self.inputs = [v for v in self.a.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.a.md.modelVariables if v.causality == "output"]
        self.a.init()
        self.b.init()
        self.t = 0.0

    def set_valid(self, t: float):
        """The inputs at t: smooth signals around the start values (test_fmus.signal)."""
        for v in self.inputs:
            port = type("P", (), {"name": v.name.split("[")[0], "unit": v.unit or "", "size": 0,
                                  "kind": v.type, "start": float(v.start or 0.0)})()
            x = signal(port, t, seed=sum(map(ord, v.name)) % 7)
            for host in (self.a, self.b):
                host.set(v.name, x)

    def steps(self, n: int):
        """n valid steps of both; the outputs must be equal (and finite) after each."""
        for _ in range(n):
            self.set_valid(self.t)
            self.a.step(self.t, H)
            self.b.step(self.t, H)
            got, want = self.a_outputs(), [self.b.get(n) for n in self.outputs]
            assert got == want, {n: (x, y) for n, x, y in zip(self.outputs, got, want) if x != y}
            assert all(math.isfinite(x) for x in got if isinstance(x, float))
            self.t += H

    def a_outputs(self):
        return [self.a.get(n) for n in self.outputs]

    def refused_step(self, text: str):
        """a's next step is Discard with one error line holding ``text``; its outputs unchanged."""
        before, n_logs = self.a_outputs(), len(self.a.logs)
        with pytest.raises(FMICallException) as exc:
            self.a.step(self.t, H)
        assert exc.value.status == DISCARD
        lines = [m for m in _errors(self.a, n_logs) if "(a)" in m]
        assert len(lines) == 1 and text in lines[0] and "\n" not in lines[0], (text, lines)
        assert self.a_outputs() == before

    def close(self):
        self.a.close()
        self.b.close()


def test_fsmc_huge_momentum_is_refused_and_the_instance_recovers(fmu_dir, unzipped):
    tw = Twins(fmu_dir, unzipped, "FsmcTwoLink")
    tw.steps(5)
    tw.set_valid(tw.t)
    tw.a.set("p[1]", 1e300)                      # issue: OK with tau = NaN
    tw.refused_step("input p[1] = 1e+300 is outside |x| <= 1e+06 (a generalised momentum (kg.m2/s))")
    tw.steps(5)                                   # valid again: the same as the twin that never saw it
    tw.close()


@pytest.mark.parametrize("name", ["AdaptiveEstimatorTwoLink", "AdaptiveEstimatorRabbit"])
def test_adaptive_estimator_huge_inputs_several_steps(fmu_dir, unzipped, name):
    """Issue: OK for three steps with huge torques and sliding variables, then d_hat = NaN."""
    tw = Twins(fmu_dir, unzipped, name)
    tw.steps(3)
    for _ in range(4):
        tw.set_valid(tw.t)
        tw.a.set("tau[1]", 1e300)
        tw.a.set("s[1]", -1e300)
        tw.refused_step("input tau[1] = 1e+300 is outside |x| <= 1e+06 (a torque (N.m)); input s[1] = -1e+300 is outside")
    assert all(math.isfinite(tw.a.get(n)) for n in tw.outputs if n.startswith("d_hat"))
    tw.steps(4)
    tw.close()


def _fmus_with(fmu_dir, port: str) -> list[str]:
    from test_fuzz_fmus import CS_FMUS
    return [n for n in CS_FMUS
            if any(v.name == port and v.causality == "input"
                   for v in read_model_description(str(fmu_dir / f"{n}.fmu")).modelVariables)]


def test_impact_count_through_setreal_is_range_checked_on_every_fmu(fmu_dir, unzipped):
    """impact_count = 1e300 through fmi2SetReal (hosts that set every variable as Real): an error
    line naming it, Fatal (pythonfmu's only failure status of a setter), the value not taken:
    fmi2GetInteger gives the previous value (the issue: SystemError inside the host), and the
    next step runs. A negative count set as an Integer is refused at the step (Discard)."""
    names = _fmus_with(fmu_dir, "impact_count")
    assert len(names) >= 9, names
    for name in names:
        host = Host(fmu_dir / f"{name}.fmu", "ic", unzipped[name])
        host.init()
        vr = [host.var["impact_count"].valueReference]
        for bad, text in ((1e300, "outside the FMI Integer range"), (2.5, "not a whole number"),
                          (math.nan, "not a whole number")):
            n_logs = len(host.logs)
            with pytest.raises(FMICallException) as exc:
                host.fmu.setReal(vr, [bad])
            assert exc.value.status == FATAL
            lines = _errors(host, n_logs)
            assert len(lines) == 1 and "impact_count" in lines[0] and repr(bad) in lines[0] and text in lines[0], lines
            assert host.fmu.getInteger(vr) == [0]
        host.fmu.setReal(vr, [1.0])                   # a whole number through setReal: taken
        assert host.fmu.getInteger(vr) == [1]
        host.step(0.0, H)
        host.set("impact_count", -1)
        with pytest.raises(FMICallException) as exc:
            host.step(H, H)
        assert exc.value.status == DISCARD
        assert "input impact_count = -1 is outside [0, 2147483647] (a count (impacts))" in _errors(host)[-1]
        host.set("impact_count", 1)
        host.step(H, H)
        host.close()


def test_walker_tiny_substep_is_refused_not_a_hang(fmu_dir):
    """Issue: substep = 1e-12 accepted and one doStep never returned (1e-8: 1.2 s per step). In a
    subprocess with a timeout: the setter refuses both (the value stays 1 ms), a 1e-6 substep is
    taken, a 10 ms step with it (1e4 substeps) is refused at once, a 1 ms step (1000) runs."""
    proc = subprocess.run([sys.executable, str(PROBE), "substep", str(fmu_dir / "TwoLinkWalker.fmu")],
                          capture_output=True, text=True, timeout=60)
    out = proc.stdout
    assert proc.returncode == 0 and out.rstrip().endswith("done"), (proc.returncode, out, proc.stderr)
    assert "substep 1e-12 refused 4 value now 0.001" in out and "substep 1e-08 refused 4 value now 0.001" in out
    assert "step 0.01 refused 2" in out and "step 0.001 ok" in out
    assert "parameter substep = 1e-12 is outside [1e-06, 1] (an RK4 substep (s), also >= step/1000)" in out
    assert "substep = 1e-06 is below h / 1000 = 1e-05 s" in out
    assert "Traceback" not in proc.stderr


TUNABLE = [("Fopid2", "Kp"), ("Fopid4", "Kd"), ("FsmcTwoLink", "Ks1"), ("FsmcRabbit", "Ks2"), ("Pid2", "Ki")]


@pytest.mark.parametrize("name, param", TUNABLE)
def test_tunable_nan_is_refused_and_the_next_steps_run(fmu_dir, unzipped, name, param):
    tw = Twins(fmu_dir, unzipped, name)
    tw.steps(3)
    start = tw.a.get(param)
    n_logs = len(tw.a.logs)
    with pytest.raises(FMICallException) as exc:
        tw.a.set(param, math.nan)                # issue: accepted (OK), then every step Discard
    assert exc.value.status == FATAL
    lines = [m for m in _errors(tw.a, n_logs) if "(a)" in m]
    assert len(lines) == 1 and f"parameter {param} = nan is outside |x| <= 1e+06" in lines[0], lines
    assert tw.a.get(param) == start              # not taken
    tw.steps(3)
    for host in (tw.a, tw.b):                    # a valid new value: taken by both, same outputs
        host.set(param, 1.5 * start)
    tw.steps(3)
    tw.close()


def test_tunable_change_the_core_refuses_is_discard_then_recovers(fmu_dir, unzipped):
    """A tunable gain inside its element range but not positive definite: the step after it is
    Discard naming it (the core is not rebuilt), and the step after a valid value runs."""
    tw = Twins(fmu_dir, unzipped, "FsmcTwoLink")
    tw.steps(3)
    tw.set_valid(tw.t)
    tw.a.set("Ks1", -5.0)
    tw.refused_step("the parameters set since the last step are refused: Ks1 = -5.0 is not positive definite")
    # an FMU state taken now (the refused value pending) and set back, also through its bytes:
    # the same instance (found by the fuzz: set_fmu_state built the core from the pending value)
    state = tw.a.fmu.getFMUstate()
    blob = tw.a.fmu.serializeFMUstate(state)
    tw.a.fmu.setFMUstate(state)
    tw.refused_step("Ks1 = -5.0 is not positive definite")
    restored = tw.a.fmu.deSerializeFMUstate(blob)
    tw.a.fmu.setFMUstate(restored)
    tw.refused_step("Ks1 = -5.0 is not positive definite")
    tw.a.set("Ks1", tw.b.get("Ks1"))
    tw.steps(4)
    tw.a.fmu.freeFMUstate(state)
    tw.a.fmu.freeFMUstate(restored)
    tw.close()


def test_overflowing_input_then_a_valid_one(fmu_dir, unzipped):
    """The issue's 32 cases: an input that overflowed left the FMU refusing every later step."""
    for name, var in (("Fopid2", "q_d[1]"), ("FractionalEstimator2", "s[2]"), ("TwoLinkGait", "last_impact_time"),
                      ("Delay2", "u[1]"), ("TwoLinkWalker", "tau[2]")):
        tw = Twins(fmu_dir, unzipped, name)
        tw.steps(2)
        for bad in (1e308, -math.inf, math.nan):
            tw.set_valid(tw.t)
            tw.a.set(var, bad)
            tw.refused_step(f"{var} = {bad!r}")
        tw.steps(3)
        tw.close()


# ---- the output check and the rollback, on a block that can overflow with valid inputs -----------------
SPIKE = '''
"""Spike: a block whose outputs overflow for inputs inside their range (tests/fmi/test_hardening.py)."""
import math
from dataclasses import dataclass
from typing import ClassVar
from fobiped_fmu.blocks.core import Port, Range, check_ranges, check_step
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


@dataclass(frozen=True)
class SpikeParams:
    """Spike parameters.

    gain: output gain (1).
    """
    gain: float = 1.0
    RANGES: ClassVar[dict] = {"gain": Range(0.0, 10.0, why="a gain")}

    def __post_init__(self):
        check_ranges(self)


class Spike:
    """y = gain * exp(u); x accumulates u * h (state); u = 7 raises after changing the state."""

    def __init__(self, params=None, **ov):
        self.params = params or SpikeParams(**ov)
        self.feedthrough = {"y": ("u",), "x": ()}
        self.reset()

    def input_ports(self):
        return [Port("u", 0, "Real", "", "input", range=Range(-1e3, 1e3, why="an exponent"))]

    def output_ports(self):
        return [Port("y", 0, "Real", "", "gain exp(u)"), Port("x", 0, "Real", "", "sum of u h")]

    def reset(self):
        self.x = 0.0
        self.hist = [0.0]
        self.outputs = {"y": 0.0, "x": 0.0}

    def step(self, t, h, inputs):
        check_step(t, h)
        u = float(inputs["u"])
        self.x += u * h
        self.hist.append(self.x)
        if u == 7.0:
            raise RuntimeError("seven")
        self.outputs = {"y": self.params.gain * math.exp(min(u, 700.0)) * (1e10 if u > 700 else 1.0), "x": self.x}
        return self.outputs

    def get_state(self):
        return {"x": self.x, "hist": list(self.hist), "outputs": dict(self.outputs)}

    def set_state(self, s):
        self.x, self.hist, self.outputs = s["x"], list(s["hist"]), dict(s["outputs"])


class Spike1(base.CoreSlave):
    """Spike block."""

    factory = CoreFactory(Spike, tunable=("gain",))
'''


@pytest.fixture(scope="module")
def spike(tmp_path_factory):
    d = tmp_path_factory.mktemp("spike")
    (d / "Spike1.py").write_text(SPIKE)
    code = f"from fobiped_fmu.fmi.build import build_fmu; print(build_fmu('Spike1', r'{d}', __import__('pathlib').Path(r'{d}')))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    path = d / "Spike1.fmu"
    assert validate(path) == []
    return path


def test_nonfinite_output_and_core_error_roll_back(spike):
    """u = 750 is inside u's range but y overflows: Discard naming y, the state (x and its history)
    as before the step; an exception inside the core after it changed its state: the same. The
    next valid step equals a twin that never saw either."""
    md = read_model_description(str(spike))
    v = {x.name: x for x in md.modelVariables}
    assert (v["u"].min, v["u"].max, v["gain"].min, v["gain"].max) == ("-1000.0", "1000.0", "0.0", "10.0")
    a, b = Host(spike, "a"), Host(spike, "b")
    b.logs = a.logs   # one list (see Twins)
    a.init()
    b.init()
    t = 0.0
    for u_bad, text in ((750.0, "non-finite output: y = inf"), (7.0, "RuntimeError: seven")):
        for host in (a, b):
            host.set("u", 0.5)
            host.step(t, H)
        t += H
        x_before = a.get("x")
        a.set("u", u_bad)
        n_logs = len(a.logs)
        with pytest.raises(FMICallException) as exc:
            a.step(t, H)
        assert exc.value.status == DISCARD
        lines = [m for m in _errors(a, n_logs) if "(a)" in m]
        assert len(lines) == 1 and text in lines[0] and "the instance kept as it was before it" in lines[0], lines
        assert a.get("x") == x_before and math.isfinite(a.get("y"))
        for host in (a, b):
            host.set("u", 0.25)
            host.step(t, H)
        assert (a.get("x"), a.get("y")) == (b.get("x"), b.get("y"))
        t += H
    sa, sb = a.fmu.getFMUstate(), b.fmu.getFMUstate()   # the whole core state, the history included
    assert a.fmu.serializeFMUstate(sa) == b.fmu.serializeFMUstate(sb)
    a.fmu.freeFMUstate(sa)
    b.fmu.freeFMUstate(sb)
    a.close()
    b.close()
