"""The range table (blocks.core.Range): its API, every core refusing the values issue 26 names, the
shipped scenarios and studies still valid, and docs/ranges.md generated from it."""

from __future__ import annotations

import glob
import math
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.blocks.core import GAIN, ORDER, Range, check_ranges, ranges_of
from fobiped_fmu.errors import InputError, ParameterError

REPO = Path(__file__).resolve().parents[2]


def test_range_contains_text_and_check():
    order = Range(0.0, 1.0, lo_open=True, why="a fractional order")
    assert [order.contains(x) for x in (1e-300, 0.5, 1.0)] == [True, True, True]
    # NaN, +-inf, the open end, non-numbers and bools are never inside
    assert not any(order.contains(x) for x in (0.0, 1.0000001, math.nan, math.inf, -math.inf, "0.5", None, True))
    assert [Range(0, 1, lo_open=True).text(), Range(1e-6, 1e-2).text(), Range(-1e6, 1e6).text(),
            Range(0.0, lo_open=True).text(), Range(0.0).text(), Range().text(), Range(0, 2 ** 31 - 1).text(),
            Range(-1.0, 1.0, True, True).text()] == \
        ["(0, 1]", "[1e-06, 0.01]", "|x| <= 1e+06", "x > 0", "x >= 0", "finite", "[0, 2147483647]", "|x| < 1"]
    t_end = Range(-1e9, 1e9, inf=True)
    assert t_end.contains(math.inf) and not t_end.contains(-math.inf) and t_end.text() == "|x| <= 1e+09 or inf"
    with pytest.raises(ParameterError, match=r"^alpha = 0.0 is outside \(0, 1\] \(a fractional order\)$"):
        order.check("alpha", 0.0)
    with pytest.raises(InputError, match=r"q\[1\] = nan is outside"):
        order.check("q[1]", math.nan, InputError)
    assert order.check("alpha", 0.5) == 0.5


def test_check_ranges_names_the_element():
    from fobiped_fmu.blocks.control.fopid import FopidParams
    assert ranges_of(FopidParams)["alpha"] is ORDER and ranges_of(FopidParams())["Kp"] is GAIN
    with pytest.raises(ParameterError, match=r"Kp\[2,1\] = 2000000.0 is outside \|x\| <= 1e\+06"):
        check_ranges(type("P", (), {"RANGES": {"Kp": GAIN}, "Kp": np.array([[1.0, 0.0], [2e6, 1.0]])})())


# the values issue 26 (items 3, 7) found accepted, each refused by the core that holds it, naming it
def _plant(**kw):
    from fobiped_fmu.blocks.plant import HybridPlant
    from fobiped_fmu.blocks.robots import two_link
    return HybridPlant(two_link(), **kw)


def _cls(path):
    mod, _, name = path.partition(":")
    return getattr(__import__(mod, fromlist=[name]), name)


@pytest.mark.parametrize("build, text", [
    (lambda: _cls("fobiped_fmu.blocks.gait.two_link:TwoLinkGaitParams")(step_time=1e-9), "step_time = 1e-09 is outside [0.01, 100]"),
    (lambda: _cls("fobiped_fmu.blocks.gait.two_link:TwoLinkGaitParams")(step_time=1e9), "step_time = 1000000000.0 is outside"),
    (lambda: _cls("fobiped_fmu.blocks.gait.two_link:TwoLinkGaitParams")(clearance=1e300), "clearance = 1e+300 is outside [0, 1000]"),
    (lambda: _cls("fobiped_fmu.blocks.control.fopid:FopidParams")(alpha=1e-300), "alpha = 1e-300 is outside [0.01, 1]"),
    (lambda: _cls("fobiped_fmu.blocks.control.fsmc:FsmcParams")(sigma=1e-300), "sigma = 1e-300 is outside [0.01, 0.99]"),
    (lambda: _cls("fobiped_fmu.blocks.control.fsmc:FsmcParams")(beta=1e300), "beta = 1e+300 is outside (0, 10]"),
    (lambda: _cls("fobiped_fmu.blocks.control.fsmc:FsmcParams")(Phi=1e300), "Phi = 1e+300 is outside [0, 10]"),
    (lambda: _cls("fobiped_fmu.blocks.estimators.fractional:FractionalEstimatorParams")(rho=1e300),
     "rho = 1e+300 is outside [1e-06, 1000]"),
    (lambda: _cls("fobiped_fmu.blocks.disturbance:DisturbanceParams")(amplitude=[[1e308, 0.0], [0.0, 0.0]], terms=2),
     "amplitude[1,1] = 1e+308 is outside |x| <= 1e+06"),
    (lambda: _plant(qdot0=[1e300, 0.0]), "qdot0[1] = 1e+300 is outside |x| <= 10000"),
    (lambda: _plant(substep=1e-12), "substep = 1e-12 is outside [1e-06, 1]"),
    (lambda: _cls("fobiped_fmu.blocks.robots.descriptions:TwoLinkParams")(m_H=1e300), "m_H = 1e+300 is outside (0, 10000]"),
])
def test_cores_refuse_nonsense_values(build, text):
    with pytest.raises(ParameterError) as exc:
        build()
    assert text in str(exc.value) and "\n" not in str(exc.value)


def test_plant_refuses_more_than_1000_substeps_per_step():
    plant = _plant(substep=1e-6)
    before = plant.get_state()
    with pytest.raises(InputError, match=r"substep = 1e-06 is below h / 1000 = 1e-05 s"):
        plant.step(0.0, 1e-2, {"tau": np.zeros(2)})
    assert plant.get_state() == before   # refused before any work
    plant.step(0.0, 1e-3, {"tau": np.zeros(2)})   # 1000 substeps: the largest step allowed


def test_shipped_scenarios_and_studies_stay_valid():
    """Every scenario with every variant loads (the cores are built), every study expands."""
    from fobiped_fmu.app.study.expand import expand
    from fobiped_fmu.app.study.format import load_study
    from fobiped_fmu.scenario.file import load_scenario
    loaded = 0
    for f in sorted(glob.glob(str(REPO / "scenarios" / "*.toml"))):
        sc = load_scenario(f)
        loaded += 1 + sum(1 for v in sc.variants if sc.variant(v.name))
    runs = sum(len(expand(load_study(f))) for f in sorted(glob.glob(str(REPO / "studies" / "*.toml"))))
    assert loaded >= 20 and runs >= 300, (loaded, runs)


def test_every_parameter_of_every_block_has_a_range():
    """Every numeric field of every block's parameter dataclass and robot's parameters has a range,
    every Real input port of every block a range."""
    import dataclasses
    from fobiped_fmu.blocks.catalogue import BLOCKS, ROBOTS
    missing = []
    classes = [s.params_class() for s in BLOCKS.values()] + [r.params_class for r in ROBOTS.values()]
    for cls in classes:
        ranges = ranges_of(cls)
        for f in dataclasses.fields(cls):
            value = f.default if f.default is not dataclasses.MISSING else None
            numeric = isinstance(value, (int, float)) and not isinstance(value, bool) or \
                (isinstance(value, tuple) and value and all(isinstance(x, (int, float)) for x in np.ravel(value)))
            if numeric and f.name not in ranges:
                missing.append(f"{cls.__name__}.{f.name}")
    for spec in BLOCKS.values():
        for robot in spec.fmus:
            core = spec.build(robot, {})
            missing += [f"{type(core).__name__} input {p.name}" for p in core.input_ports()
                        if p.kind != "Boolean" and p.range is None]
    assert missing == []


def test_docs_ranges_md_is_the_generated_table():
    from fobiped_fmu.blocks.ranges_doc import ranges_markdown
    text = ranges_markdown()
    assert (REPO / "docs" / "ranges.md").read_text(encoding="utf-8") == text, \
        "docs/ranges.md is stale: python3 -m fobiped_fmu.blocks.ranges_doc > docs/ranges.md"
    assert "| `sigma` | `[0.01, 0.99]` |" in text and "| `impact_count` | Integer |  | `[0, 2147483647]` |" in text
