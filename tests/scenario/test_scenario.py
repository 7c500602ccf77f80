"""Scenario loader: shipped files, validation messages, overrides, variants, lookup."""

import math
import shutil

import numpy as np
import pytest

from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import list_scenarios, load_scenario, scenarios_dir


def test_shipped_two_link_scenarios_load():
    names = list_scenarios()
    for n in ("two_link_fractional", "two_link_no_estimate", "two_link_adaptive", "fopid_alpha_sweep"):
        assert n in names
    sc = load_scenario("two_link_fractional")
    assert (sc.robot, sc.estimator, sc.step, sc.stop, sc.n_steps) == ("two_link", "fractional", 1e-3, 10.0, 10000)
    assert sc.plant["kappa"] == 0.1 and sc.plant["slope"] == pytest.approx(7.5 * math.pi / 180, abs=1e-15)
    assert load_scenario("two_link_no_estimate").estimator == "none"
    assert load_scenario("two_link_no_estimate").fsmc["use_estimate"] is False
    assert load_scenario("two_link_adaptive").estimator_params == {"Ke1": 12.5, "Ke2": 7.5}
    sw = load_scenario("fopid_alpha_sweep")
    assert sw.experiment == "fopid_sweep" and sw.sweep["alpha"] == [0.25, 0.6, 0.9, 1.0]


def test_disturbances_follow_the_paper():
    sc = load_scenario("two_link_fractional")
    np.testing.assert_allclose(sc.d_ext(3.0, 2), [25 * math.cos(6.0), 0.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sc.d_ext(6.0, 2), [0.0, 25 * math.sin(15.0)], rtol=0, atol=1e-12)
    assert np.all(sc.d_ext(1.999, 2) == 0) and sc.d_ext(2.0, 2)[0] == 25 * math.cos(4.0)
    assert np.all(sc.d_ext(4.0, 2) == 0) and np.all(sc.d_ext(7.0, 2) == 0)     # [t_start, t_end)
    assert sc.disturbance_windows() == [(2.0, 4.0), (5.0, 7.0)]


def test_variant_and_overrides():
    sc = load_scenario("two_link_fractional")
    v = sc.variant("kappa_minus")
    assert v.plant["kappa"] == -0.1 and sc.plant["kappa"] == 0.1
    assert load_scenario("two_link_fractional:kappa_minus").plant["kappa"] == -0.1
    o = sc.apply_overrides({"plant.kappa": -0.1, "fopid.alpha": 0.6, "time.stop": 5.0})
    assert (o.plant["kappa"], o.fopid["alpha"], o.n_steps) == (-0.1, 0.6, 5000)
    with pytest.raises(ScenarioError, match="no variant 'nope'"):
        sc.variant("nope")


@pytest.mark.parametrize("ov,needle", [
    ({"fopid.alfa": 0.5}, r"unknown key 'alfa'; valid keys: alpha, Kp"),
    ({"plant.kapa": 0.1}, r"unknown key 'kapa'.*kappa"),
    ({"fopid.alpha": 1.5}, r"fopid: alpha = 1.5 is outside"),
    ({"fsmc.sigma": "x"}, r"fsmc"),
    ({"fsmc.Ks3": [[1.0, 2.0], [0.0, 1.0]]}, r"Ks3.*(symmetric|one positive number)"),  # gains are scalars (issue 13)
    ({"estimator_params.rho": 0.0}, r"rho = 0.0 must be > 0"),
    ({"time.step": -1e-3}, r"time.step"),
    ({"time.stop": -1.0}, r"time.stop"),
    ({"estimator": "kalman"}, r"estimator: 'kalman' is not one of"),
    ({"robot": "asimo"}, r"robot"),
    ({"cosim.algorithm": "newton"}, r"cosim.algorithm"),
    ({"fsmc.use_estimate": "yes"}, r"use_estimate"),
    ({"plant.q0": [0.1]}, r"plant.q0: expected a list of 2"),
    ({"nosection.x": 1}, r"unknown section 'nosection'"),
])
def test_validation_errors_name_the_key(ov, needle):
    with pytest.raises(ScenarioError, match=needle):
        load_scenario("two_link_fractional", ov)


def test_dict_scenario_and_disturbance_validation():
    base = load_scenario("two_link_fractional").to_dict()
    base["disturbance"] = [{"joint": 3, "kind": "cos", "amplitude": 1.0}]
    with pytest.raises(ScenarioError, match=r"disturbance\[0\].joint: 3 must be <= 2"):
        load_scenario(base)
    base["disturbance"] = [{"joint": 1, "kind": "square"}]
    with pytest.raises(ScenarioError, match="kind"):
        load_scenario(base)
    base["disturbance"] = [{"joint": 1, "kind": "const", "amplitude": 2.0, "t_start": 1.0, "t_stop": 2.0}]
    with pytest.raises(ScenarioError, match="unknown key 't_stop'"):
        load_scenario(base)
    base["disturbance"] = [{"joint": 2, "kind": "const", "amplitude": 2.0, "t_start": 1.0}]
    sc = load_scenario(base)
    assert list(sc.d_ext(100.0, 2)) == [0.0, 2.0]
    with pytest.raises(ScenarioError, match="unknown key 'colour'"):
        load_scenario({**base, "colour": "red"})


def test_unknown_name_and_env_override(tmp_path, monkeypatch):
    with pytest.raises(ScenarioError, match="no scenario 'no_such'"):
        load_scenario("no_such")
    shutil.copy(scenarios_dir() / "two_link_adaptive.toml", tmp_path / "mine.toml")
    monkeypatch.setenv("FOBIPED_SCENARIOS", str(tmp_path))
    assert list_scenarios() == ["mine"]
    assert load_scenario("mine").estimator == "adaptive"
    (tmp_path / "bad.toml").write_text("name = 'bad'\n[time\n")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario("bad")


def test_every_problem_is_reported_at_once_with_file_and_key(tmp_path):
    # three bad keys in three sections (a time value, a block parameter, an unknown key) and a second
    # bad parameter in the same block: one ScenarioError names all four, each line with file and key
    bad = tmp_path / "three_bad.toml"
    bad.write_text('name = "three_bad"\nrobot = "two_link"\nestimator = "fractional"\n'
                   '[time]\nstop = 1.0\nstep = -0.001\n'
                   '[plant]\n[gait]\n'     # the sections a closed loop must state (issue 26)
                   '[fopid]\nalpha = 1.5\nmethod = "fast"\n'
                   '[fsmc]\nsigmaa = 0.85\n[estimator_params]\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    problems = info.value.problems
    assert len(problems) == 4, problems
    assert all(p.startswith("three_bad.toml: ") for p in problems)
    msg = str(info.value)
    assert msg.startswith("three_bad.toml: 4 problems:")
    for needle in ("time.step: -0.001 must be > 0", "fopid: alpha = 1.5 is outside ",
                   "fopid: method = 'fast' is not one of", "fsmc: unknown key 'sigmaa'"):
        assert sum(needle in p for p in problems) == 1, (needle, problems)
        assert needle in msg


def test_one_problem_is_one_line():
    with pytest.raises(ScenarioError) as info:
        load_scenario("two_link_fractional", {"fsmc.sigma": 1.5})
    assert info.value.problems == [str(info.value)] and "\n" not in str(info.value)
    assert str(info.value).startswith("two_link_fractional.toml: fsmc: sigma = 1.5")
