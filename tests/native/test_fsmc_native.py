"""The fsmc kernel (kernels/fsmc.c) against the Python core Fsmc on the recorded inputs of the paper cases.

Two comparisons on each recorded sequence (tests/native/recording.py: the (t, h, inputs) the FSMC saw
in the in-process reference run, 10 s through every impact):

* **exact**: the Python core with its three operators (D^-(1-σ), D^(1-σ), ∫) replaced by the C
  operators of kernels/fractional.c (ctypes, ``COperator``) against the kernel: every output equal
  bit for bit. This checks the kernel's own arithmetic (model terms, p_r, boundary layer, sliding
  law, the implicit torso on RABBIT, stamps, prediction, memory policies) with nothing left to
  tolerance.
* **end to end**: the unmodified Python core (numpy engines) against the kernel, max |Δ| per output
  relative to the output's largest magnitude over the run, <= 1e-12. What is not bit-identical there
  is the fractional operators' round-off order (numpy's dot products in the SOE / full-memory sums
  against the C loops of kernels/fractional.c, measured there), which the sliding law carries into
  tau; measured 10 s figures are in the report of this kernel (about 1e-16 relative for tau).
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.native.harness import NativeCore, python_core

from .recording import max_difference, record_block, replay

MODEL = {"two_link": "FsmcTwoLink", "rabbit": "FsmcRabbit"}
CASES = ["two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_fractional", "rabbit_adaptive", "rabbit_no_estimate"]
END_TO_END_REL = 1e-12     # the fractional operators' round-off order (module docstring)


def _robot(scenario: str) -> str:
    return "rabbit" if scenario.startswith("rabbit") else "two_link"


def _fmu_params(model: str, params: dict) -> dict:
    """The recorded block parameters that are FMU parameters (the robot's own are fixed in the FMU)."""
    from fobiped_fmu.native.modeldesc import interface
    names = {s.arg for s in interface(model).specs}
    return {k: v for k, v in params.items() if k in names}


# ---------------------------------------------------------------------------- C operators in Python
class _Msg(ctypes.Structure):
    _fields_ = [("text", ctypes.c_char * 512)]


class COperator:
    """A fob_frac operator of the kernel's own library with the Python operator protocol (step,
    reset, permute_channels), to put the C operators into the Python core."""

    def __init__(self, lib, kind: int, alpha: float, channels: int, method: int):
        self.lib, self.ch = lib, channels
        self.op = ctypes.c_void_p()
        msg = _Msg()
        rc = lib.fob_frac_create(ctypes.byref(self.op), kind, ctypes.c_double(alpha), channels, method,
                                 ctypes.c_size_t(0), None, ctypes.byref(msg))
        assert rc == 0, msg.text
        self._x = (ctypes.c_double * channels)()
        self._y = (ctypes.c_double * channels)()

    def step(self, x, h):
        self._x[:] = [float(v) for v in np.asarray(x, dtype=float).ravel()]
        msg = _Msg()
        rc = self.lib.fob_frac_step(self.op, self._x, ctypes.c_double(h), self._y, ctypes.byref(msg))
        assert rc == 0, msg.text
        return np.array(self._y[:])

    def reset(self):
        self.lib.fob_frac_reset(self.op)

    def permute_channels(self, perm):
        msg = _Msg()
        assert self.lib.fob_frac_permute(self.op, (ctypes.c_int * self.ch)(*perm), ctypes.byref(msg)) == 0

    def __del__(self):
        try:
            self.lib.fob_frac_destroy(self.op)
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass


def with_c_operators(core, lib):
    """The Python Fsmc ``core`` with its operators replaced by C ones of ``lib`` (same kinds, orders,
    method); returns core."""
    m, a = core.m, 1.0 - core.params.sigma
    method = 0 if core.params.method == "soe" else 1
    core._I = COperator(lib, 1, a, m, method)
    core._D = COperator(lib, 0, a, m, method)
    core._J = COperator(lib, 1, 1.0, m, method)
    core._impacts.operators = (core._I, core._D, core._J)
    return core


def _exact(a: list[dict], b: list[dict]):
    """(step, port) of the first difference, None when every output is equal bit for bit."""
    for k, (x, y) in enumerate(zip(a, b)):
        for name in y:
            if not np.array_equal(np.asarray(x[name]), np.asarray(y[name])):
                return k, name, x[name], y[name]
    return None


def _pair(scenario, algorithm="gauss-seidel", **extra):
    rec = record_block(scenario, "fsmc", 10.0, algorithm)
    model = MODEL[_robot(scenario)]
    params = {**_fmu_params(model, rec.params), **extra}
    return rec, model, params


# ---------------------------------------------------------------------------- the paper cases
@pytest.mark.slow
@pytest.mark.parametrize("scenario", CASES)
def test_paper_case_replay(scenario):
    rec, model, params = _pair(scenario)
    assert rec.impacts >= 8 and not rec.fallen and len(rec.steps) == 10001
    nat = NativeCore(model, **params)
    out_c = replay(nat, rec.steps)
    # exact: the Python core on the C operators
    ref_c = replay(with_c_operators(python_core(model, **params), nat._lib), rec.steps)
    assert _exact(out_c, ref_c) is None, _exact(out_c, ref_c)
    # end to end: the Python core as it is (it is also the recorded reference run's block)
    ref = replay(python_core(model, **params), rec.steps)
    diff = max_difference(ref, out_c)
    print(f"\n{scenario} fsmc end to end: " + ", ".join(f"{k} {d:.3g} ({rel:.3g} of {s:.3g})"
                                                        for k, (d, s, rel) in diff.items()))
    for name, (d, scale, rel) in diff.items():
        assert rel <= END_TO_END_REL, (name, d, scale, rel)
    # the recorded reference outputs are the fresh Python core's (the replay is faithful)
    assert _exact(ref, rec.outputs) is None


@pytest.mark.slow
@pytest.mark.parametrize("variant", [
    {"memory_policy": "keep"}, {"memory_policy": "relabel"}, {"method": "full"}, {"Phi": 0.0},
    {"horizon": 3, "memory_policy": "relabel"}, {"estimate_policy": False, "memory_policy": "relabel"},
    {"use_estimate": False, "sigma": 0.6, "zeta": 0.3, "mu": 0.4, "beta": 1.2}])
@pytest.mark.parametrize("scenario", ["two_link_adaptive", "rabbit_fractional"])
def test_variants_on_recorded_inputs_bit_for_bit(scenario, variant):
    """Every parameter and policy path on the recorded sequences (replayed open loop), on the C operators."""
    rec, model, params = _pair(scenario, **variant)
    steps = rec.steps[:4000] if variant.get("method") == "full" else rec.steps
    nat = NativeCore(model, **params)
    out_c = replay(nat, steps)
    ref_c = replay(with_c_operators(python_core(model, **params), nat._lib), steps)
    assert _exact(out_c, ref_c) is None, _exact(out_c, ref_c)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["two_link_adaptive", "rabbit_adaptive"])
def test_jacobi_stamps_and_prediction(scenario):
    """Under Jacobi the FSMC sees stale stamps at every impact (segment_r: hold; segment_e: the
    policy on d_hat) and has horizon = 1 (prediction): bit for bit on the C operators."""
    rec, model, params = _pair(scenario, "jacobi")
    assert params["horizon"] >= 1
    stale = [i for i in (s[2] for s in rec.steps) if i["segment_r"] != i["impact_count"]]
    assert len(stale) >= 5       # the hold path runs
    nat = NativeCore(model, **params)
    out_c = replay(nat, rec.steps)
    ref_c = replay(with_c_operators(python_core(model, **params), nat._lib), rec.steps)
    assert _exact(out_c, ref_c) is None, _exact(out_c, ref_c)
    diff = max_difference(replay(python_core(model, **params), rec.steps), out_c)
    assert all(rel <= END_TO_END_REL for _, _, rel in diff.values()), diff


# ---------------------------------------------------------------------------- state, tune, errors
def _short(scenario="two_link_adaptive", n=2500):
    rec, model, params = _pair(scenario)
    return rec.steps[:n], model, params


@pytest.mark.parametrize("scenario", ["two_link_adaptive", "rabbit_adaptive"])
@pytest.mark.parametrize("method", ["soe", "full"])
def test_state_round_trip_mid_run(scenario, method):
    steps, model, params = _short(scenario)
    params["method"] = method
    params["horizon"] = 2
    nat = NativeCore(model, **params)
    # past the first impact (two-link ~0.7 s, RABBIT ~0.5 s), then save
    k = next(i for i, s in enumerate(steps) if s[2]["impact_count"] >= 1) + 50
    replay(nat, steps[:k])
    blob = nat.get_state()
    cont = replay(nat, steps[k:])
    nat.set_state(blob)
    assert nat.get_state() == blob
    again = replay(nat, steps[k:])
    assert _exact(cont, again) is None
    other = NativeCore(model, **params)   # a fresh instance continues the same way
    other.set_state(blob)
    assert _exact(cont, replay(other, steps[k:])) is None
    nat.reset()
    assert nat.get_state() == NativeCore(model, **params).get_state()


def test_malformed_state_is_refused_and_the_state_kept():
    steps, model, params = _short()
    nat = NativeCore(model, **params)
    replay(nat, steps[:800])
    blob = nat.get_state()
    for bad in (blob[:-1], blob[:10], b"", b"x" * len(blob), blob + b"\0",
                NativeCore("AdaptiveEstimatorTwoLink").get_state(),
                NativeCore(model, **{**params, "horizon": 4}).get_state(),
                NativeCore(model, **{**params, "method": "full"}).get_state()):
        with pytest.raises(StateError):
            nat.set_state(bad)
        assert nat.get_state() == blob
    with pytest.raises(StateError):   # a two-link state into the RABBIT kernel
        NativeCore("FsmcRabbit").set_state(blob)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e300, -1e300])
@pytest.mark.parametrize("model", ["FsmcTwoLink", "FsmcRabbit"])
def test_non_finite_and_huge_inputs_discard_with_the_state_unchanged(model, bad):
    scenario = "rabbit_adaptive" if model == "FsmcRabbit" else "two_link_adaptive"
    steps, model, params = _short(scenario, 1200)
    k = next(i for i, s in enumerate(steps) if s[2]["impact_count"] >= 1)   # at an impact sample
    nat = NativeCore(model, **params)
    replay(nat, steps[:k])
    blob = nat.get_state()
    t, h, ins = steps[k]
    names = [(p.name, max(p.size, 1)) for p in nat.input_ports() if p.kind == "Real"]
    discarded = 0
    for port, size in names:
        for j in range(size):
            mod = {key: (v.copy() if isinstance(v, np.ndarray) else v) for key, v in ins.items()}
            mod[port][j] = bad
            try:
                out = nat.step(t, h, mod)
            except InputError as exc:
                discarded += 1
                text = str(exc)
                if not np.isfinite(bad):
                    assert f"{port}[{j + 1}]" in text, text   # names the input element
                else:
                    assert f"{port}[{j + 1}] = {bad!r}" in text, text   # the largest input: the culprit
                assert nat.get_state() == blob, (port, j)
                continue
            # accepted: every output finite (never a non-finite output with OK)
            assert all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in out.values()), (port, j, out)
            nat.set_state(blob)
    if not np.isfinite(bad):
        assert discarded == sum(s for _, s in names)
    # the instance lives on: the recorded continuation is the one without the bad sample
    ref = NativeCore(model, **params)
    replay(ref, steps[:k])
    assert _exact(replay(nat, steps[k:k + 200]), replay(ref, steps[k:k + 200])) is None


def test_huge_momentum_names_the_input():
    steps, model, params = _short("two_link_adaptive", 10)
    nat = NativeCore(model, **params)
    t, h, ins = steps[0]
    mod = dict(ins, p=np.array([1e300, -1e300]))
    with pytest.raises(InputError, match=r"p\[1\] = 1e\+300"):
        nat.step(t, h, mod)


@pytest.mark.parametrize("kw,needle", [
    ({"sigma": 1.0}, "sigma = 1 is outside (0, 1)"), ({"sigma": 0.0}, "sigma"), ({"zeta": 1.5}, "zeta"),
    ({"mu": -0.1}, "mu"), ({"beta": 0.0}, "beta = 0 must be > 0"), ({"Ks1": -1.0}, "Ks1 = -1 is not positive definite"),
    ({"Ks4": 0.0}, "Ks4"), ({"Ks2": float("nan")}, "Ks2"), ({"Phi": -0.01}, "Phi = -0.01"),
    ({"Phi": float("inf")}, "Phi"), ({"horizon": 51}, "horizon = 51"), ({"horizon": -1}, "horizon = -1"),
    ({"memory_policy": 3}, "memory_policy = 3"), ({"method": 2}, "method = 2")])
def test_bad_parameters(kw, needle):
    with pytest.raises(ParameterError) as exc:
        NativeCore("FsmcTwoLink", **kw)
    assert needle in str(exc.value)


def test_ports_and_defaults_match_the_python_core():
    for model in ("FsmcTwoLink", "FsmcRabbit"):
        nat, ref = NativeCore(model), python_core(model)
        assert [(p.name, p.size, p.kind) for p in nat.input_ports()] == \
               [(p.name, p.size, p.kind) for p in ref.input_ports()]
        assert [(p.name, p.size, p.kind) for p in nat.output_ports()] == \
               [(p.name, p.size, p.kind) for p in ref.output_ports()]
        for k, v in ref.outputs.items():
            assert np.array_equal(np.asarray(nat.outputs[k]), np.asarray(v))
        # preal: sigma, beta, zeta, mu, Ks1..Ks4, Phi; pint: use_estimate, memory_policy, method, horizon,
        # estimate_policy (the ParamSpec order the kernel reads)
        assert nat.params_flat["preal"] == [0.85, 1.75, 0.5, 0.75, 25.0, 5.0, 15.0, 10.0, 0.0]
        assert nat.params_flat["pint"] == [1, 2, 0, 0, 1]


def test_tune_gains_mid_run_is_the_rebuilt_core():
    """A tunable change (Ks1..Ks4, use_estimate) is the pythonfmu FMU's rebuild + set_state."""
    steps, model, params = _short("rabbit_adaptive", 3000)
    nat, ref = NativeCore(model, **params), python_core(model, **params)
    a, b = replay(nat, steps[:1500]), replay(ref, steps[:1500])
    new = {"Ks1": 30.0, "Ks3": 12.0, "Ks4": 8.0, "use_estimate": False}
    nat.tune(**new)
    state = ref.get_state()
    ref = python_core(model, **{**params, **new})
    ref.set_state(state)
    a, b = replay(nat, steps[1500:]), replay(ref, steps[1500:])
    diff = max_difference(b, a)
    assert all(rel <= END_TO_END_REL for _, _, rel in diff.values()), diff
    with pytest.raises(ParameterError, match="sigma is not tunable"):
        nat.tune(sigma=0.7)
    with pytest.raises(ParameterError, match="Ks2 = -1 is not positive definite"):
        nat.tune(Ks2=-1.0)


@pytest.mark.parametrize("policy", ["keep", "relabel", "reset"])
def test_discard_at_an_impact_sample_undoes_the_policy(policy):
    """A Discard at the impact sample, after the policy changed the operators (relabel: permuted,
    reset: restarted), puts them back: the state is the one before the step."""
    steps, model, params = _short("rabbit_adaptive", 1200)
    params["memory_policy"] = policy
    k = next(i for i, s in enumerate(steps) if s[2]["impact_count"] >= 1)
    nat = NativeCore(model, **params)
    replay(nat, steps[:k])
    blob = nat.get_state()
    t, h, ins = steps[k]
    with pytest.raises(InputError, match=r"p\[2\] = 1e\+300"):
        nat.step(t, h, dict(ins, p=np.array([0.0, 1e300, 0.0, 0.0, 0.0])))
    assert nat.get_state() == blob
    ref = NativeCore(model, **params)
    replay(ref, steps[:k])
    assert _exact(replay(nat, steps[k:k + 300]), replay(ref, steps[k:k + 300])) is None
