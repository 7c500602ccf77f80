"""A scenario is resolved once, at the API/CLI boundary (issue 23, "resolve once").

Counted with wrappers around the validation (scenario.file._validated) and the robot model build
(blocks.robots.get_robot; every model is built through it), for one ``fobiped_fmu.run`` of
two_link_fractional (2 variants) with ``time.stop = 0.2``. Before this change: 6 validations and
10 model builds for ``reference=True``, 6 and 13 for ``algorithm="jacobi"`` (the file validated
with each of its variants, then again with the overrides, each validation building a model; the
loop, the FMU parameters and the metrics building theirs).
"""

from __future__ import annotations

import pickle
from contextlib import contextmanager
from unittest import mock

import pytest

import fobiped_fmu
import fobiped_fmu.blocks.robots as robots
import fobiped_fmu.loop.fmu_system as fmu_system
import fobiped_fmu.scenario.file as scenario_file
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import list_scenarios, load_scenario, require_scenario, resolve_scenario

OVERRIDES = {"time.stop": 0.2}


@contextmanager
def counting():
    """{"validated", "models", "check_scenario"}: calls while the block runs."""
    counts = {"validated": 0, "models": 0, "check_scenario": 0}

    def wrap(key, fn):
        def counted(*a, **k):
            counts[key] += 1
            return fn(*a, **k)
        return counted

    with mock.patch.object(scenario_file, "_validated", wrap("validated", scenario_file._validated)), \
            mock.patch.object(robots, "get_robot", wrap("models", robots.get_robot)), \
            mock.patch.object(fmu_system, "check_scenario", wrap("check_scenario", fmu_system.check_scenario)):
        yield counts


def test_reference_run_validates_once_and_builds_two_models():
    with counting() as n:
        res = fobiped_fmu.run("two_link_fractional", reference=True, overrides=OVERRIDES)
    assert res.summary["algorithm"] == "reference"
    assert n["validated"] == 1
    # 2 models: the Scenario's (built by its validation, shared by the FSMC's and estimator's nominal
    # model, the gait's slope default and the metrics: Scenario.robot_model) and the plant core's own
    # (the catalogue's plant rule builds it from the plant's parameters, as the plant FMU does)
    assert n["models"] <= 2, n


def test_fmu_run_validates_once_checks_once(fmu_dir):
    with counting() as n:
        res = fobiped_fmu.run("two_link_fractional", algorithm="jacobi", overrides=OVERRIDES, fmu_dir=fmu_dir)
    assert res.summary["algorithm"] == "jacobi" and type(res.summary["algorithm"]) is str
    assert n["validated"] == 1 and n["check_scenario"] == 1, n
    # 6 models: the Scenario's (1, shared by the FMU parameters and the metrics), and the ones the FMUs
    # build for themselves inside this process (pythonfmu runs them in process): the plant FMU 2 (its
    # instance and its core at initialisation), the gait 1 (its slope), the FSMC 1 and the estimator 1
    # (their nominal models). An FMU builds its own: it cannot be handed a model across FMI.
    assert n["models"] <= 6, n


def test_summary_json_writes_the_plain_algorithm_name(fmu_dir, tmp_path):
    import json

    fobiped_fmu.run("two_link_fractional", algorithm="jacobi", overrides={"time.stop": 0.05}, fmu_dir=fmu_dir,
                    out_dir=tmp_path / "run", animation=False)
    assert '"algorithm": "jacobi"' in (tmp_path / "run" / "summary.json").read_text()
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["algorithm"] == "jacobi"


def test_load_variant_and_overrides_validate_once():
    with counting() as n:
        sc = load_scenario("two_link_fractional")
    assert n["validated"] == 1            # the variants are not validated at load
    with counting() as n:
        v = load_scenario("two_link_fractional:kappa_minus", {"time.stop": 1.0})
        r = resolve_scenario("two_link_fractional", {"time.stop": 1.0}, "kappa_minus")
        d = sc.derived("kappa_minus", {"time.stop": 1.0})
    assert n["validated"] == 3            # one each
    assert v == r == d and v.name == "two_link_fractional:kappa_minus" and v.plant["kappa"] == -0.1
    assert v == sc.variant("kappa_minus").apply_overrides({"time.stop": 1.0})
    with counting() as n:
        assert resolve_scenario(v) is v   # a Scenario without overrides is not validated again
    assert n["validated"] == 0


def test_a_variant_is_validated_when_applied():
    raw = load_scenario("two_link_fractional").to_dict()
    raw["variants"] = [{"name": "bad", "overrides": {"fopid.alpha": 1.5}}]
    sc = load_scenario(raw)               # loads: the variant is not applied
    with pytest.raises(ScenarioError, match=r"variants\[0\] \(bad\): fopid: alpha = 1.5 is outside"):
        sc.variant("bad")
    with pytest.raises(ScenarioError, match=r"variants\[0\] \(bad\): fopid: alpha = 1.5"):
        load_scenario(raw, {"time.stop": 1.0}, variant="bad")
    raw["variants"].append({"name": "good", "overrides": {"fopid.alpha": 0.6}})
    with pytest.raises(ScenarioError, match=r"^fsmc: sigma = 1.5") as info:   # the overrides' own problem
        load_scenario(raw, {"fsmc.sigma": 1.5}, variant="good")
    assert "variants" not in str(info.value)
    raw["variants"] = [{"name": "typo", "overrides": {"fopidd.alpha": 0.5}}]
    with pytest.raises(ScenarioError, match=r"variants\[0\] \(typo\): override 'fopidd.alpha': unknown section"):
        load_scenario(raw)                # the form of a variant is checked at load


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_variant_is_valid(name):
    sc = load_scenario(name)
    for v in sc.variants:                 # what the load no longer does for every run
        assert sc.variant(v.name).name == f"{name}:{v.name}"


def test_internal_functions_take_a_scenario():
    from fobiped_fmu.loop.controller import ControllerStack
    from fobiped_fmu.loop.reference import build_blocks, core_loop, run_reference_loop

    for fn in (build_blocks, core_loop, run_reference_loop, ControllerStack):
        with pytest.raises(TypeError, match="expected a Scenario.*got str 'two_link_fractional'"):
            fn("two_link_fractional")
    with pytest.raises(TypeError, match="got dict"):
        require_scenario({"name": "x"}, "here")


def test_one_closed_loop_check():
    sweep = load_scenario("fopid_alpha_sweep")
    for call in (lambda: fobiped_fmu.run(sweep, reference=True), lambda: fobiped_fmu.run(sweep),
                 lambda: fobiped_fmu.loop.reference.run_reference(sweep),
                 lambda: fobiped_fmu.loop.fmu_system.check_scenario(sweep)):
        with pytest.raises(ScenarioError, match="'fopid_alpha_sweep' is a 'fopid_sweep' experiment, not a "
                                                "closed loop; run it with fobiped_fmu.loop.reference.run_fopid_sweep"):
            call()


def test_algorithm_is_validated_at_the_boundary():
    from fobiped_fmu.algorithm import Algorithm

    with pytest.raises(ScenarioError, match="algorithm = 'newton' is not one of"):
        fobiped_fmu.run("two_link_fractional", algorithm="newton", overrides=OVERRIDES)
    with pytest.raises(ScenarioError, match="algorithm = 'newton' is not one of"):
        fobiped_fmu.run("two_link_fractional", algorithm="newton", reference=True, overrides=OVERRIDES)
    sc = load_scenario("two_link_fractional", {"cosim.algorithm": "jacobi"})
    assert sc.cosim["algorithm"] is Algorithm.JACOBI and sc.raw["cosim"]["algorithm"] == "jacobi"
    assert sc.fsmc_horizon() == 1 and sc.fsmc_horizon(Algorithm.GAUSS_SEIDEL) == 0


def test_scenario_pickles_without_its_model():
    sc = load_scenario("two_link_fractional")
    model = sc.robot_model()
    assert sc.robot_model() is model      # built once (by the validation)
    back = pickle.loads(pickle.dumps(sc))
    assert back == sc and "_robot" not in back.__dict__
    assert back.robot_model().m == model.m
