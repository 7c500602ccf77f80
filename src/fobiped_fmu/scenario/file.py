"""Scenario files (TOML) -> validated :class:`Scenario` objects.

A scenario names the robot, the blocks' parameters, disturbances, model error, step, stop time and
metrics; the monolithic reference loop (``fobiped_fmu.loop.reference``) and the co-simulation master read
the same files. Format (units SI, angles in rad; what a scenario must state: see "Required" below)::

    name = "two_link_fractional"            # required; the file stem by convention; a safe folder
                                            # name (the results folder): letters, digits, _ - .,
                                            # 1 to 100 characters, not . or ..
    description = "..."
    experiment = "closed_loop"              # "closed_loop" (default) | "fopid_sweep"
    robot = "two_link"                      # "two_link" | "rabbit"            (closed_loop)
    estimator = "fractional"                # "none" | "fractional" | "adaptive"
    plant_form = "cs"                       # "cs" (FMI 2.0 co-simulation plant) | "me" (FMI 3.0
                                            # Model Exchange plant integrated by cosim.me)

    [time]      start = 0.0   stop = 10.0   step = 1e-3                    (s; stop > start, step > 0)
    [cosim]     algorithm = "gauss-seidel"  # "jacobi" | "gauss-seidel" | "event-sync"
                record_every = 1            # record every k-th communication point (int >= 1)
                latency = 0                 # added samples of actuator latency between fsmc.tau and
                                            # plant.tau (int, 0..50): a Delay block in the loop
    [plant]     kappa = 0.1, q0 = [...], qdot0 = [...], the HybridPlant options (substep,
                fall_height, min_swing_ahead, stance_leg, foot0) and the robot's physical parameters
                (two-link: a, b, m, m_H, g, slope, mu) as overrides
    [gait]      the gait's parameters (two-link: TwoLinkGaitParams; RABBIT: RabbitGaitParams)
    [fopid]     alpha, Kp, Kd, Ki, method, memory_policy                    (FopidParams)
    [fsmc]      sigma, beta, zeta, mu, Ks1..Ks4, use_estimate, memory_policy, method, Phi, horizon
                (FsmcParams; horizon defaults to the loop's latency: cosim.latency, plus 1 under
                Jacobi, see Scenario.fsmc_horizon)
    [estimator_params]  fractional: rho, sigma, mu, Ks3, Ks4, memory_policy, method
                        adaptive: Ke1, Ke2, memory_policy
                        (sigma, mu, Ks3, Ks4 default to the [fsmc] values: the estimator relies on them)
    [[disturbance]]  joint = 1 (1-based, of the n plant coordinates), kind = "cos" | "sin" | "const",
                     amplitude = 25.0 (N.m), omega = 2.0 (rad/s), t_start = 2.0, t_end = 4.0 (s)
                     # d_ext[joint] += A cos(omega t) | A sin(omega t) | A  for t_start <= t < t_end
    disturbance_scale = 1.0                 # factor on every [[disturbance]] amplitude (>= 0)
    disturbance_phase = 0.0                 # rad added to omega t of every cos/sin term: A cos(omega t + phi)
                     # (applied as the two terms A cos(phi) cos(omega t) - A sin(phi) sin(omega t),
                     # so every consumer of Scenario.disturbances sees plain cos/sin terms)
    [metrics]   window = [0.5, 10.0] (s; ordered, not before time.start; a window past the stop, e.g.
                of a short --stop, runs with no metric: results.metrics' ``no_metric``),
                exclude_after_impact = 0.05 (s; a stated value at most the window's length);
                cosim.record_every must leave
                10 recorded samples in the window
    [[variants]] name = "kappa_minus", description = "...", overrides = { "plant.kappa" = -0.1 }
                # names: safe folder names as ``name``, unique
                # checked at load for their form (name, keys, override sections); validated in full
                # when applied (Scenario.variant, "name:variant", run(..., variant=))
    [sweep]     (experiment = "fopid_sweep") alpha = [0.25, 0.6, 0.9, 1.0], Kp, Kd, Ki, e0 = 1.0,
                method = "soe", settle_band = 0.02 (fraction of |e0|)

Required (REQUIRED; a file cut short is refused, not run on the defaults of what it lost): a closed
loop states ``name``, ``robot``, [time] (with stop and step), [plant], [gait], [fopid], [fsmc] and,
with an estimator, [estimator_params] (a section may be empty: its defaults); a fopid_sweep states
``name``, ``experiment``, [time] and [sweep]. Every other key and section is optional.

Files are read by :func:`read_toml`: a regular file only (a FIFO, a device, a symlink to one is
refused without reading it), at most 1 MB, UTF-8 without BOM, no NUL, arrays and inline tables
nested at most 32 deep, numbers of at most 100 digits; every problem, a TOML syntax error included,
is one line naming the file, the line and the column.

Names passed to :func:`load_scenario` are resolved against the shipped ``scenarios/`` folder
(or ``$FOBIPED_SCENARIOS``; fobiped_fmu.resources). Validation reports every problem at once: one
ScenarioError whose message has a line per problem, each naming the file and the key (also as the
list ``exc.problems``): unknown keys (with the valid ones), wrong types, values out of range; the
blocks' own parameter checks (ParameterError, the ranges of their ``RANGES`` tables) are run too,
reported with the section name (each bad key of a section separately); when every section passes,
every block of the closed loop is built as the reference loop and the FMUs build it
(``BlockSpec.build`` with :meth:`Scenario.block_parameters`), and the initial state and the
disturbance amplitudes are checked against the plant's port ranges: a scenario that loads starts.
Each mistake is reported once.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fobiped_fmu.algorithm import ALGORITHMS, Algorithm
from fobiped_fmu.blocks.catalogue import ESTIMATOR_KINDS, ROBOTS as CATALOGUE_ROBOTS, robot_entry
from fobiped_fmu.errors import ParameterError, ScenarioError
from fobiped_fmu.blocks.disturbance import DISTURBANCE_KINDS, Disturbance, disturbance_vector

ROBOTS = tuple(CATALOGUE_ROBOTS)              # the catalogue's robots and estimator kinds
ESTIMATORS = tuple(ESTIMATOR_KINDS)
EXPERIMENTS = ("closed_loop", "fopid_sweep")
TOP_KEYS = ("name", "description", "experiment", "robot", "estimator", "time", "cosim", "plant", "gait",
            "fopid", "fsmc", "estimator_params", "disturbance", "metrics", "variants", "sweep", "plant_form")
PLANT_FORMS = ("cs", "me")  # plant FMU: FMI 2.0 co-simulation | FMI 3.0 Model Exchange (cosim.me)
SECTIONS = ("time", "cosim", "plant", "gait", "fopid", "fsmc", "estimator_params", "metrics", "sweep")
PLANT_OWN_KEYS = ("kappa", "q0", "qdot0", "substep", "fall_height", "min_swing_ahead", "stance_leg", "foot0")
DISTURBANCE_KEYS = ("joint", "kind", "amplitude", "omega", "t_start", "t_end")
SWEEP_KEYS = ("alpha", "Kp", "Kd", "Ki", "e0", "method", "settle_band")
VARIANT_KEYS = ("name", "description", "overrides")
DISTURBANCE_ALL_KEYS = ("disturbance_scale", "disturbance_phase")  # top-level: every [[disturbance]] at once
TOP_KEYS = TOP_KEYS + DISTURBANCE_ALL_KEYS


def scenarios_dir() -> Path:
    """The scenarios folder: $FOBIPED_SCENARIOS, else the shipped scenarios (fobiped_fmu.resources)."""
    from fobiped_fmu.resources import scenarios_dir as _scenarios_dir
    return _scenarios_dir()


def list_scenarios() -> list[str]:
    """Names (file stems) of the scenario files in :func:`scenarios_dir`."""
    d = scenarios_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


# ----------------------------------------------------------------------------------------- helpers
def _err(where: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{where}: {msg}")


def check_keys(where: str, table: dict, valid, error: type = ScenarioError) -> None:
    """Raise ``error`` naming every key of ``table`` not in ``valid`` (and listing the valid ones)."""
    unknown = [k for k in table if k not in valid]
    if unknown:
        raise error(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
                    f"valid keys: {', '.join(valid)}")



def _table(where: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _err(where, f"expected a table, got {type(value).__name__} ({_short(value)})")
    return value


def _number(where: str, value, *, lo=None, hi=None, lo_open=False, integer=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(where, f"expected a number, got {type(value).__name__} ({_short(value)})")
    if integer and (not isinstance(value, int) and not float(value).is_integer()):
        raise _err(where, f"expected an integer, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise _err(where, f"{value!r} is not finite")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _err(where, f"{value!r} must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        raise _err(where, f"{value!r} must be <= {hi}")
    return int(v) if integer else v


def _choice(where: str, value, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise _err(where, f"{_short(value)} is not one of {choices}")
    return value


def _param_fields(cls) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclass(frozen=True)
class Variant:
    name: str
    overrides: dict
    description: str = ""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Sections are plain dicts (treat them as read-only); ``raw`` is the
    validated source dict (``apply_overrides`` works on it)."""

    name: str
    description: str
    experiment: str
    robot: str
    estimator: str
    start: float
    stop: float
    step: float
    cosim: dict
    plant: dict
    gait: dict
    fopid: dict
    fsmc: dict
    estimator_params: dict
    disturbances: tuple
    metrics: dict
    variants: tuple
    sweep: dict
    raw: dict = field(repr=False)
    source: str | None = None
    plant_form: str = "cs"
    #: the robot model of [plant]'s physical parameters, built once by the validation (robot_model())
    _robot: object = field(default=None, init=False, repr=False, compare=False)

    def __getstate__(self) -> dict:   # pickled (a study's runs) without the model: it is rebuilt on demand
        return {k: v for k, v in self.__dict__.items() if k != "_robot"}

    # --------------------------------------------------------------- time grid (t_k = t0 + k h)
    @property
    def n_steps(self) -> int:
        """Number N of macro steps: t_N = start + N step is the stop time (rounded to the grid)."""
        return int(round((self.stop - self.start) / self.step))

    def time_at(self, k: int) -> float:
        return self.start + k * self.step

    # --------------------------------------------------------------- plant pieces
    def robot_params(self) -> dict:
        """The robot's physical parameter overrides from [plant]."""
        return robot_entry(self.robot).split(self.plant)[0]

    def robot_model(self):
        """The RobotModel of the robot with [plant]'s physical parameters (the controllers' nominal
        model), built once per Scenario: the one the validation built, shared by its users."""
        if self._robot is None:
            object.__setattr__(self, "_robot", robot_entry(self.robot).model(**self.robot_params()))
        return self._robot

    def plant_options(self) -> dict:
        return robot_entry(self.robot).split(self.plant)[1]

    def d_ext(self, t: float, n: int) -> np.ndarray:
        """External disturbance vector (n,) at time t (``signals.disturbance_vector``)."""
        return disturbance_vector(self.disturbances, t, n)

    def disturbance_windows(self) -> list[tuple[float, float]]:
        return list(dict.fromkeys((d.t_start, d.t_end) for d in self.disturbances if d.amplitude != 0.0))

    # --------------------------------------------------------------- overrides / variants
    def to_dict(self) -> dict:
        return copy.deepcopy(self.raw)

    def apply_overrides(self, overrides: dict | None) -> "Scenario":
        """A new Scenario with dotted-key overrides, e.g. {"plant.kappa": -0.1, "fopid.alpha": 0.6,
        "estimator": "adaptive", "time.stop": 5.0}; re-validated (once)."""
        return self.derived(None, overrides)

    def variant(self, name: str) -> "Scenario":
        """The scenario with its [[variants]] ``name`` applied (named "<name>:<variant>", no
        variants of its own), validated here: a variant is validated when it is applied."""
        return self.derived(name)

    def derived(self, variant: str | None = None, overrides: dict | None = None) -> "Scenario":
        """The scenario with ``variant`` applied, then ``overrides``: one validation (none when both
        are empty: the scenario itself). A variant's own problems are named ``variants[i] (name)``."""
        if not variant and not overrides:
            return self
        raw, where = self.raw, ""
        if variant:
            i, v = self._variant(variant)
            raw = overridden({k: x for k, x in raw.items() if k != "variants"}, v.overrides)
            raw["name"] = f"{self.name}:{variant}"
            where = f"variants[{i}] ({variant})"
        if not overrides:
            return _from_dict(raw, self.source, where, of_variant=True)
        try:
            # (a variant's Scenario, named "<name>:<variant>", keeps its name)
            return _from_dict(overridden(raw, overrides), self.source, of_variant=bool(variant) or ":" in self.name)
        except ScenarioError:
            if variant:
                self.derived(variant)   # error path only: a problem of the variant itself is named as such
            raise

    def _variant(self, name: str) -> tuple[int, Variant]:
        for i, v in enumerate(self.variants):
            if v.name == name:
                return i, v
        raise ScenarioError(f"scenario {self.name!r} has no variant {name!r} "
                            f"(variants: {', '.join(v.name for v in self.variants) or 'none'})")

    @property
    def latency(self) -> int:
        """[cosim] latency: samples of actuator latency (a Delay block between fsmc.tau and plant.tau)."""
        return int(self.cosim.get("latency", 0))

    def fsmc_horizon(self, algorithm: str | None = None) -> int:
        """The FSMC's prediction horizon (samples): [fsmc] horizon if given, else the loop's latency
        between the FSMC's input sample and the first sample its torque acts in: cosim.latency
        (the Delay block) plus 1 when the blocks are stepped in parallel (Jacobi)."""
        if "horizon" in self.fsmc:
            return int(self.fsmc["horizon"])
        algorithm = algorithm or self.cosim["algorithm"]
        return self.latency + (1 if algorithm == Algorithm.JACOBI else 0)

    def fsmc_parameters(self, algorithm: str | None = None) -> dict:
        """[fsmc] completed with the prediction horizon for ``algorithm`` (see fsmc_horizon)."""
        return {**self.fsmc, "horizon": self.fsmc_horizon(algorithm)}

    def block_parameters(self, algorithm: str | None = None) -> dict[str, dict]:
        """Instance -> parameters ({core field: value}) of a closed-loop scenario, the completions of
        the scenario's sections that the FMU system, the in-process loop and the validation share
        (``loop.block_parameters``):

        * plant: [plant] (robot parameters and the plant's own) with ``t0`` = the scenario start;
        * gait: [gait], the two-link gait's ``slope`` defaulting to the robot's, RABBIT's
          ``gait_file`` replaced by the numbers it holds (blocks.gait.rabbit.resolve_gait_file);
        * fopid: [fopid]; fsmc: [fsmc] with the prediction horizon for ``algorithm``
          (fsmc_horizon), ``use_estimate`` false without an estimator;
        * estimator: [estimator_params] completed from [fsmc] (estimator_defaults);
        * delay: ``samples`` = cosim.latency (only with a latency).
        """
        from fobiped_fmu.blocks.catalogue import block_for

        def plain(section):
            return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in section.items()}

        plant = plain(self.plant)
        plant["t0"] = self.start
        gait = plain(self.gait)
        if "gait_file" in gait:   # RABBIT: the file's numbers (the FMUs have no String parameter)
            from fobiped_fmu.blocks.gait.rabbit import resolve_gait_file
            gait = plain(resolve_gait_file(gait))
        defaults = block_for("gait", self.robot).robot_defaults   # e.g. the two-link gait's slope
        if defaults:
            model = self.robot_model()
            for name, attr in defaults:
                gait.setdefault(name, float(getattr(model, attr)))
        fsmc = self.fsmc_parameters(algorithm)
        params = {"plant": plant, "gait": gait, "fopid": dict(self.fopid), "fsmc": fsmc}
        if self.estimator == "none":
            fsmc["use_estimate"] = False
        else:
            params["estimator"] = dict(self.estimator_defaults())
        if self.latency:
            params["delay"] = {"samples": self.latency}
        return params

    def estimator_defaults(self) -> dict:
        """[estimator_params] completed with the values the estimator takes from other sections (the
        catalogue's ``section_defaults``: the fractional estimator's sigma, mu, Ks3, Ks4, method from [fsmc])."""
        out = dict(self.estimator_params)
        if self.estimator != "none":
            from fobiped_fmu.blocks.catalogue import block_for
            for section, keys in block_for("estimator", self.robot, self.estimator).section_defaults:
                table = getattr(self, section)
                for k in keys:
                    if k not in out and k in table:
                        out[k] = table[k]
        return out


def overridden(raw: dict, overrides: dict) -> dict:
    """A deep copy of the raw scenario dict with the overrides ("section.key" or a top-level key) applied."""
    out = copy.deepcopy(raw)
    for key, value in overrides.items():
        parts = str(key).split(".")
        if len(parts) > 2:
            raise ScenarioError(f"override {key!r}: expected 'section.key' or a top-level key")
        if len(parts) == 1:
            if parts[0] not in TOP_KEYS or parts[0] in SECTIONS:
                raise ScenarioError(f"override {key!r}: unknown top-level key; valid: "
                                    f"{', '.join(k for k in TOP_KEYS if k not in SECTIONS)}")
            out[parts[0]] = value
        else:
            sec, k = parts
            if sec not in SECTIONS:
                raise ScenarioError(f"override {key!r}: unknown section {sec!r}; valid: {', '.join(SECTIONS)}")
            out.setdefault(sec, {})
            out[sec] = dict(out[sec])
            out[sec][k] = value
    return out


# ----------------------------------------------------------------------------------------- validation
class _Problems:
    """The problems of one validation, collected so that one ScenarioError reports them all: a
    check that fails is recorded (its message names the key) and the validation goes on, with a
    default in place of the bad value (the way ``cosim.System.validate`` reports a system)."""

    def __init__(self):
        self.items: list[str] = []

    def add(self, where: str, msg: str) -> None:
        self.items.append(f"{where}: {msg}")

    def extend(self, exc: ScenarioError) -> None:
        self.items.extend(getattr(exc, "problems", None) or [str(exc)])

    def value(self, check, *args, default=None, **kwargs):
        """check(*args, **kwargs), or ``default`` with its problem recorded."""
        try:
            return check(*args, **kwargs)
        except ScenarioError as exc:
            self.extend(exc)
            return default

    @contextlib.contextmanager
    def group(self):
        """Checks that depend on each other: the group stops at its first problem, the rest goes on."""
        try:
            yield
        except ScenarioError as exc:
            self.extend(exc)


def _scenario_error(problems: list[str], prefix: str = "") -> ScenarioError:
    """One ScenarioError for every problem (``.problems``: one line each, naming the file and key)."""
    lines = [_cut(p if not prefix or p.startswith(prefix + ": ") else f"{prefix}: {p}") for p in problems]
    if len(lines) == 1:
        exc = ScenarioError(lines[0])
    else:
        head = f"{prefix}: " if prefix else ""
        exc = ScenarioError(f"{head}{len(lines)} problems:\n  " + "\n  ".join(lines))
    exc.problems = lines
    return exc


#: longest line of a problem (a long value, e.g. a 1 MB string, is cut in the message)
PROBLEM_WIDTH = 400


def _cut(line: str) -> str:
    line = " ".join(line.split()) if "\n" in line else line
    return line if len(line) <= PROBLEM_WIDTH else line[:PROBLEM_WIDTH - 3] + "..."


def _build_problems(where: str, table: dict, build) -> list[str]:
    """The problems ``build(table)`` (a block's parameter class) raises; when it fails, each key is
    also tried alone, so that every bad key is named, not only the first the class checks."""
    def message(exc):
        return f"{where}: wrong type: {exc}" if isinstance(exc, TypeError) else f"{where}: {exc}"

    try:
        build(table)
        return []
    except (ValueError, TypeError) as exc:   # ParameterError included
        first = message(exc)
    alone = []
    for k, v in table.items():
        try:
            build({k: v})
        except (ValueError, TypeError) as exc:
            alone.append(message(exc))
    return alone or [first]


def _check_gain(where: str, k: str, v, m: int) -> None:
    """The one rule for gains in a scenario: a positive number (times the identity). The cores
    also take vectors and matrices, but the FMUs carry one value per gain, and the reference loop
    and the co-simulation must run the same scenario."""
    from fobiped_fmu.blocks.core import gain_matrix
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(f"{where}.{k}", f"{_short(v)}: a gain is one positive number (times the identity) "
                   "on every path (reference loop and FMUs)")
    if not math.isfinite(float(v)):
        raise _err(f"{where}.{k}", f"{v!r} is not finite: a gain is one positive number")
    try:
        gain_matrix(k, v, m)
    except (ValueError, TypeError) as exc:
        raise _err(where, str(exc)) from None


def _validate_block(P: _Problems, where: str, table: dict, cls, derived: tuple, build=None,
                    gains: tuple = (), m: int = 0) -> dict:
    """A block section: unknown keys, the gains (one positive number each), then the block's own
    parameter checks (``build``) on the keys that passed."""
    valid = tuple(k for k in _param_fields(cls) if k not in derived)
    P.value(check_keys, where, table, valid)
    known = {k: v for k, v in table.items() if k in valid}
    for k in gains:
        if k in known:
            try:
                _check_gain(where, k, known[k], m)
            except ScenarioError as exc:
                P.extend(exc)
                del known[k]
    if build is not None:
        P.items.extend(_build_problems(where, known, build))
    return dict(table)


#: largest number of plant RK4 substeps per communication step (plant.substep >= time.step / this)
MAX_SUBSTEPS = 1000
#: largest number of communication steps of one run
MAX_STEPS = 10 ** 7


def _scaled_and_phased(disturbances: list, d: dict) -> list:
    """disturbance_scale multiplies every amplitude; disturbance_phase phi turns A cos(w t) into
    A cos(phi) cos(w t) - A sin(phi) sin(w t) and A sin(w t) into A cos(phi) sin(w t) + A sin(phi) cos(w t)
    (const terms unchanged). Defaults (1, 0) leave the terms exactly as written."""
    scale = _number("disturbance_scale", d.get("disturbance_scale", 1.0), lo=0.0)
    phase = _number("disturbance_phase", d.get("disturbance_phase", 0.0))
    out = []
    for dist in disturbances:
        a = dist.amplitude * scale if scale != 1.0 else dist.amplitude
        if phase == 0.0 or dist.kind == "const":
            out.append(dataclasses.replace(dist, amplitude=a))
            continue
        other = "sin" if dist.kind == "cos" else "cos"
        sign = -1.0 if dist.kind == "cos" else 1.0
        out.append(dataclasses.replace(dist, amplitude=a * math.cos(phase)))
        out.append(dataclasses.replace(dist, kind=other, amplitude=sign * a * math.sin(phase)))
    return out


def _from_dict(d: dict, source: str | None = None, where: str = "", of_variant: bool = False) -> Scenario:
    """_validated with the file's name (and ``where``, e.g. "variants[0] (fast)") in front of every
    problem (problems name the file and the key). ``of_variant``: ``d`` is a variant applied (its
    name "<name>:<variant>")."""
    try:
        return _validated(d, source, of_variant)
    except ScenarioError as exc:
        problems = getattr(exc, "problems", None) or [str(exc)]
        if where:
            problems = _scenario_error(problems, where).problems
        name = Path(source).name if source else ""
        if name or where:
            raise _scenario_error(problems, name) from None
        raise


def _time_grid(tt: dict) -> tuple[float, float, float]:
    start = _number("time.start", tt.get("start", 0.0))
    stop = _number("time.stop", tt.get("stop", 10.0))
    step = _number("time.step", tt.get("step", 1e-3), lo=0.0, lo_open=True)
    if not stop > start:
        raise _err("time.stop", f"{stop!r} must be > time.start = {start!r}")
    nsteps = (stop - start) / step
    if not nsteps <= MAX_STEPS:   # (also an infinite count: a step of 1e-300 s)
        raise _err("time.step", f"{step!r} makes {nsteps:.3g} steps over [{start!r}, {stop!r}] "
                   f"(at most {MAX_STEPS})")
    if abs(nsteps - round(nsteps)) > 1e-6 * max(1.0, nsteps):
        raise _err("time.step", f"{step!r} does not divide stop - start = {stop - start!r}")
    if nsteps > MAX_STEPS:
        raise _err("time.step", f"{step!r} makes {round(nsteps)} steps over [{start!r}, {stop!r}] "
                   f"(at most {MAX_STEPS})")
    return start, stop, step


def _array_of_tables(P: _Problems, d: dict, key: str) -> list:
    """d[key] as a list ([[key]] in TOML; [] when absent or, with its problem recorded, not a list)."""
    value = d.get(key, [])
    if not isinstance(value, list):
        P.add(key, f"expected an array of tables [[{key}]], got {_short(value)}")
        return []
    return value


def _disturbance(where: str, dd, n: int, start: float) -> Disturbance:
    dd = _table(where, dd)
    check_keys(where, dd, DISTURBANCE_KEYS)
    if "joint" not in dd:
        raise _err(where, "'joint' is required (1-based plant coordinate)")
    joint = _number(f"{where}.joint", dd["joint"], lo=1, hi=n, integer=True)
    kind = _choice(f"{where}.kind", dd.get("kind", "const"), DISTURBANCE_KINDS)
    t_s = _number(f"{where}.t_start", dd.get("t_start", start))
    t_e = dd.get("t_end", math.inf)
    t_e = math.inf if t_e == math.inf else _number(f"{where}.t_end", t_e)
    if not t_e > t_s:
        raise _err(f"{where}.t_end", f"{t_e!r} must be > t_start = {t_s!r}")
    return Disturbance(joint=joint, kind=kind, amplitude=_number(f"{where}.amplitude", dd.get("amplitude", 0.0)),
                       omega=_number(f"{where}.omega", dd.get("omega", 0.0)), t_start=t_s, t_end=t_e)


def _validated(d: dict, source: str | None = None, of_variant: bool = False) -> Scenario:
    if not isinstance(d, dict):
        raise ScenarioError(f"a scenario must be a table/dict, got {type(d).__name__}")
    P = _Problems()
    P.value(check_keys, "scenario", d, TOP_KEYS)
    raw = copy.deepcopy(d)
    name = d.get("name")
    P.value(_check_name, "name", name, variant_of=of_variant)
    P.value(_required, d)
    desc = d.get("description", "")
    if not isinstance(desc, str):
        P.add("description", f"expected a string, got {desc!r}")
    experiment = P.value(_choice, "experiment", d.get("experiment", "closed_loop"), EXPERIMENTS, default=None)
    robot = P.value(_choice, "robot", d.get("robot", "two_link"), ROBOTS, default=None)
    estimator = P.value(_choice, "estimator", d.get("estimator", "none"), ESTIMATORS, default=None)
    plant_form = P.value(_choice, "plant_form", d.get("plant_form", "cs"), PLANT_FORMS, default="cs")
    tt = P.value(_table, "time", d.get("time"), default={})
    P.value(check_keys, "time", tt, ("start", "stop", "step"))
    grid = P.value(_time_grid, tt)
    start, stop, step = grid or (0.0, 10.0, 1e-3)
    cosim = dict(P.value(_table, "cosim", d.get("cosim"), default={}))
    P.value(check_keys, "cosim", cosim, ("algorithm", "record_every", "latency"))
    cosim.setdefault("algorithm", Algorithm.GAUSS_SEIDEL.value)
    cosim.setdefault("record_every", 1)
    cosim.setdefault("latency", 0)
    cosim["latency"] = P.value(_number, "cosim.latency", cosim["latency"], lo=0, hi=50, integer=True, default=0)
    if P.value(_choice, "cosim.algorithm", cosim["algorithm"], ALGORITHMS) is not None:
        cosim["algorithm"] = Algorithm(cosim["algorithm"])   # validated here, an Algorithm inside
    every = P.value(_number, "cosim.record_every", cosim["record_every"], lo=1, integer=True)
    metrics = dict(P.value(_table, "metrics", d.get("metrics"), default={}))
    P.value(check_keys, "metrics", metrics, ("window", "exclude_after_impact"))
    win = None
    with P.group():
        metrics.setdefault("window", [min(0.5, start + 0.5 * (stop - start)), stop])
        win = metrics["window"] = _window(metrics["window"], start if grid else None)
    # a stated exclusion is bounded by the window it thins out (the default 0.05 s is never refused:
    # a short --stop, whose window shrinks or lies past the stop, still runs)
    stated = "exclude_after_impact" in metrics
    metrics["exclude_after_impact"] = P.value(_exclusion, metrics.get("exclude_after_impact", 0.05),
                                              (win[1] - win[0]) if stated and win is not None else None,
                                              default=0.05)
    if grid and every is not None and win is not None:
        P.value(_check_record_every, every, win, start, stop, step)

    sections = {}
    for sec in ("plant", "gait", "fopid", "fsmc", "estimator_params", "sweep"):
        sections[sec] = dict(P.value(_table, sec, d.get(sec), default={}))
    plant, gait, fopid, fsmc, est, sweep = sections.values()
    disturbances: list[Disturbance] = []
    model = None

    if experiment == "closed_loop" and robot is not None:
        disturbances, model = _closed_loop(P, d, robot, estimator, start, step if grid else None, plant, gait,
                                           fopid, fsmc, est)
        if estimator is None:
            estimator = "none"   # (refused above: the Scenario below is not made)
        if sweep:
            P.add("sweep", "only for experiment = 'fopid_sweep'")
    elif experiment == "fopid_sweep":
        _fopid_sweep(P, sweep, {"plant": plant, "gait": gait, "fopid": fopid, "fsmc": fsmc, "estimator_params": est})

    variants, seen = [], {}
    for i, vv in enumerate(_array_of_tables(P, d, "variants")):
        where = f"variants[{i}]"
        with P.group():
            vv = _table(where, vv)
            check_keys(where, vv, VARIANT_KEYS)
            vname = vv.get("name")
            _check_name(f"{where}.name", vname)
            if vname in seen:
                raise _err(f"{where}.name", f"{vname!r} is also the name of variants[{seen[vname]}]: "
                           "variant names must be unique")
            seen[vname] = i
            ov = _table(f"{where}.overrides", vv.get("overrides", {}))
            try:   # the form of its overrides (known sections); the values are validated when it is applied
                overridden({}, ov)
            except ScenarioError as exc:
                raise _scenario_error([str(exc)], f"variants[{i}] ({vname})") from None
            variants.append(Variant(name=vname, overrides=dict(ov), description=str(vv.get("description", ""))))

    if P.items:
        raise _scenario_error(P.items)
    sc = Scenario(name=name, description=desc, experiment=experiment, robot=robot, estimator=estimator,
                  start=start, stop=stop, step=step, cosim=cosim, plant=plant, gait=gait, fopid=fopid,
                  fsmc=fsmc, estimator_params=est, disturbances=tuple(disturbances), metrics=metrics,
                  variants=tuple(variants), sweep=sweep, raw=raw, source=source, plant_form=plant_form)
    if model is not None:   # the robot model the validation built (Scenario.robot_model)
        object.__setattr__(sc, "_robot", model)
    if experiment == "closed_loop":
        problems = _built(sc)
        if problems:
            raise _scenario_error(problems)
    return sc


def _check_name(where: str, name, variant_of: bool = False) -> str:
    """``name`` when it is a safe folder name (the results folder is named after it; the one rule,
    :func:`fobiped_fmu.files.folder_name_problem`: letters, digits, ``_ - .``, 1 to 100 characters,
    not ``.`` or ``..``); ``variant_of``: also ``<name>:<variant>``, a variant's Scenario."""
    from fobiped_fmu.files import folder_name_problem
    parts = name.split(":", 1) if variant_of and isinstance(name, str) else [name]
    for part in parts:
        problem = folder_name_problem(part)
        if problem:
            shown = _short(name)
            raise _err(where, problem if part is name else f"{shown}: {problem}")
    return name


#: the keys and sections a scenario must state (no defaults: a file cut short is refused)
REQUIRED = {"closed_loop": ("name", "robot", "time", "plant", "gait", "fopid", "fsmc"),
            "fopid_sweep": ("name", "experiment", "time", "sweep")}


def _required(d: dict) -> None:
    """ScenarioError naming what the scenario does not state of what defines its experiment
    (REQUIRED; [estimator_params] too with an estimator; [time] with stop and step)."""
    experiment = d.get("experiment", "closed_loop")
    if not isinstance(experiment, str) or experiment not in REQUIRED:
        return   # (refused as such)
    need = [k for k in REQUIRED[experiment] if k not in d and k != "name"]
    if experiment == "closed_loop" and d.get("estimator", "none") not in ("none", None) \
            and "estimator_params" not in d:
        need.append("estimator_params")
    tt = d.get("time")
    if isinstance(tt, dict):
        need += [f"time.{k}" for k in ("stop", "step") if k not in tt]
    if need:
        what = ", ".join(f"[{k}]" if k in SECTIONS else k for k in need)
        raise _err("scenario", f"does not state {what} (a {experiment} scenario must state "
                   f"{', '.join(f'[{k}]' if k in SECTIONS else k for k in REQUIRED[experiment])}; "
                   "a file cut short is refused, not run on defaults)")


def _window(win, start: float | None) -> list[float]:
    """metrics.window [t_from, t_to]: two numbers, ordered, not before time.start (a window past the
    stop is allowed: the run then has no metric, results.metrics says so)."""
    if not (isinstance(win, (list, tuple)) and len(win) == 2):
        raise _err("metrics.window", f"expected [t_from, t_to], got {_short(win)}")
    w0, w1 = (_number(f"metrics.window[{i}]", w) for i, w in enumerate(win))
    if not w1 > w0:
        raise _err("metrics.window", f"[{w0:g}, {w1:g}]: the end must be after the start")
    if start is not None and w0 < start - 1e-12:
        raise _err("metrics.window", f"[{w0:g}, {w1:g}] starts before time.start = {start:g} s: the window "
                   "must lie inside the run")
    return [w0, w1]


def _exclusion(value, length: float | None) -> float:
    """metrics.exclude_after_impact: seconds >= 0, at most the metrics window's length (``length``:
    window end - start; an exclusion longer than that leaves no sample after any impact)."""
    x = _number("metrics.exclude_after_impact", value, lo=0.0)
    if length is not None and x > length:
        raise _err("metrics.exclude_after_impact", f"{value!r} s is longer than the metrics window "
                   f"({length:g} s)")
    return x


#: fewest recorded samples record_every may leave in the metrics window
MIN_WINDOW_SAMPLES = 10


def _check_record_every(every: int, win: list, start: float, stop: float, step: float) -> None:
    """cosim.record_every: at most the run's steps, and (when > 1) leaving MIN_WINDOW_SAMPLES
    recorded samples in the part of the metrics window the run covers."""
    n = int(round((stop - start) / step))
    if every > max(n, 1):
        raise _err("cosim.record_every", f"{every} is more than the run's {n} steps")
    lo, hi = max(win[0], start), min(win[1], stop)
    if every > 1 and hi > lo:
        samples = int(math.floor((hi - lo) / (every * step) + 1e-9)) + 1
        if samples < MIN_WINDOW_SAMPLES:
            raise _err("cosim.record_every", f"{every} leaves {samples} recorded sample(s) in the metrics window "
                       f"[{lo:g}, {hi:g}] s (at least {MIN_WINDOW_SAMPLES}; lower it)")


def _built(sc: "Scenario") -> list[str]:
    """The problems of building every block of a closed-loop Scenario whose sections passed their
    checks (the catalogue's one construction rule, BlockSpec.build, with Scenario.block_parameters:
    what the reference loop and the FMUs build), each named by its section; and the initial state
    and the disturbances against the plant's port ranges. [] when everything builds."""
    from fobiped_fmu.blocks.catalogue import block_for
    params = sc.block_parameters()
    nominal, rp = sc.robot_model(), sc.robot_params()
    out, plant = [], None
    for inst, table in params.items():
        spec = block_for(inst, sc.robot, sc.estimator)
        where = spec.section or inst
        if inst == "delay":
            where = "cosim.latency"
        try:
            if inst == "plant":   # the plant rule on the validation's model (the same robot parameters)
                core = spec.core_class()(nominal, **robot_entry(sc.robot).split(table)[1])
            else:
                core = spec.build(sc.robot, table, model=nominal, robot_params=rp)
        except Exception as exc:   # noqa: BLE001 - any failure of a block's construction is the scenario's
            msg = " ".join(str(exc).split())
            what = "" if isinstance(exc, ValueError) else f"{type(exc).__name__}: "   # ParameterError: as it is
            out.append(f"{where}: {what}{_short(msg, 300, text=True)}")
            continue
        if inst == "plant":
            plant = core
    if plant is None:
        return out
    ports = {p.name: p for p in list(plant.input_ports()) + list(plant.output_ports())}
    for key, port in (("q0", "q"), ("qdot0", "qdot")):
        rng = getattr(ports.get(port), "range", None)
        if rng is not None and key in sc.plant:
            for i, x in enumerate(sc.plant[key]):
                if not rng.contains(x):
                    out.append(f"plant.{key}[{i}]: {x!r} is outside {rng.text()}"
                               + (f" ({rng.why})" if rng.why else "") + f", the range of the plant's {port}")
                    break
    rng = getattr(ports.get("d_ext"), "range", None)
    if rng is not None:
        why = (f" ({rng.why})" if rng.why else "") + ", the range of the plant's d_ext"
        scale = float(sc.raw.get("disturbance_scale", 1.0))
        scaled = []   # one message per mistake: a bad amplitude, else a scale that makes one bad
        for i, dd in enumerate(sc.raw.get("disturbance", [])):
            a = float(dd.get("amplitude", 0.0))
            if not rng.contains(a):
                out.append(f"disturbance[{i}].amplitude: {a!r} is outside {rng.text()}{why}")
            elif not rng.contains(a * scale):
                scaled.append(f"disturbance[{i}].amplitude {a:g} x {scale:g} = {a * scale:g}")
        if scaled:
            out.append(f"disturbance_scale: {scale!r} makes {', '.join(scaled[:3])}"
                       f"{' ...' if len(scaled) > 3 else ''}: outside {rng.text()}{why}")
    return out


def _closed_loop(P: _Problems, d: dict, robot: str, estimator: str, start: float, step: float | None,
                 plant: dict, gait: dict, fopid: dict, fsmc: dict, est: dict) -> tuple[list[Disturbance], object]:
    """The closed loop's sections (plant, blocks, disturbances); returns the disturbances and the
    robot model of [plant]'s parameters (None when they have a problem). ``step`` is None when
    [time] is invalid (then the checks against it are skipped)."""
    from fobiped_fmu.blocks.catalogue import block_for
    from fobiped_fmu.blocks.plant import HybridPlant
    from fobiped_fmu.blocks.robots import get_robot
    entry = robot_entry(robot)
    n = entry.n
    robot_keys = entry.param_fields
    before = len(P.items)
    P.value(check_keys, "plant", plant, PLANT_OWN_KEYS + robot_keys)
    rp = {k: v for k, v in plant.items() if k in robot_keys}
    model = None
    try:
        model = get_robot(robot, **rp)
    except ParameterError as exc:
        P.add("plant", str(exc))
    except TypeError as exc:
        P.add("plant", f"wrong type: {exc}")
    if "kappa" in plant:
        P.value(_number, "plant.kappa", plant["kappa"])
    for key in ("q0", "qdot0"):
        if key in plant:
            with P.group():
                v = plant[key]
                if not (isinstance(v, (list, tuple)) and len(v) == n):
                    raise _err(f"plant.{key}", f"expected a list of {n} numbers, got {_short(v)}")
                for i, x in enumerate(v):
                    _number(f"plant.{key}[{i}]", x)
    if "substep" in plant:
        with P.group():
            sub = _number("plant.substep", plant["substep"])
            if step is not None and not step / MAX_SUBSTEPS <= sub <= step * (1 + 1e-12):
                raise _err("plant.substep", f"{sub!r} s is outside [time.step / {MAX_SUBSTEPS} = "
                           f"{step / MAX_SUBSTEPS:g}, time.step = {step:g}] s (the RK4 substep of one "
                           "communication step)")
    if model is not None and len(P.items) == before:   # the plant's own checks, on a plant section without problems
        try:
            HybridPlant(model, **{k: v for k, v in plant.items() if k in PLANT_OWN_KEYS})
        except ParameterError as exc:
            P.add("plant", str(exc))
        except (TypeError, ValueError) as exc:
            P.add("plant", f"{exc}")
    own = model
    if model is None:
        model = get_robot(robot)          # the blocks are checked against the robot's dimensions
    m = model.m
    for role in ("gait", "fopid", "fsmc", "estimator"):   # each block section, by the catalogue
        if role == "estimator" and estimator is None:   # an invalid estimator: reported once, as such
            continue
        if role == "estimator" and estimator == "none":
            if est:
                P.add("estimator_params", f"given but estimator = 'none' (keys {', '.join(est)})")
            continue
        spec = block_for(role, robot, estimator or "none")
        cls, fixed = spec.params_class(), spec.fixed(robot)
        fixed = {k: v for k, v in fixed.items() if k in cls.__dataclass_fields__}
        _validate_block(P, spec.section, {"gait": gait, "fopid": fopid, "fsmc": fsmc, "estimator": est}[role],
                        cls, spec.derived(robot), lambda t, cls=cls, fixed=fixed: cls(**t, **fixed), spec.gains, m)
    # estimator = "none" with use_estimate: d_hat is the FSMC's unconnected input (0), tau = tau_eq
    disturbances = []
    for i, dd in enumerate(_array_of_tables(P, d, "disturbance")):
        dist = P.value(_disturbance, f"disturbance[{i}]", dd, n, start)
        if dist is not None:
            disturbances.append(dist)
    return P.value(_scaled_and_phased, disturbances, d, default=disturbances), own


def _fopid_sweep(P: _Problems, sweep: dict, unused: dict) -> None:
    """[sweep] of experiment = "fopid_sweep" (completed in place with its defaults)."""
    from fobiped_fmu.blocks.fractional import METHODS
    P.value(check_keys, "sweep", sweep, SWEEP_KEYS)
    with P.group():
        alphas = sweep.setdefault("alpha", [0.25, 0.6, 0.9, 1.0])
        if not isinstance(alphas, list) or not alphas:
            raise _err("sweep.alpha", f"expected a non-empty list, got {_short(alphas)}")
        for i, a in enumerate(alphas):
            a = _number(f"sweep.alpha[{i}]", a)
            if not 0.0 < a <= 1.0:
                raise _err(f"sweep.alpha[{i}]", f"{a!r} is outside (0, 1]")
    for k, dflt in (("Kp", 5.0), ("Kd", 1.5), ("Ki", 2.5)):
        sweep[k] = P.value(_number, f"sweep.{k}", sweep.get(k, dflt), lo=0.0, lo_open=True)
    sweep["e0"] = P.value(_number, "sweep.e0", sweep.get("e0", 1.0))
    sweep["settle_band"] = P.value(_number, "sweep.settle_band", sweep.get("settle_band", 0.02), lo=0.0, lo_open=True)
    sweep["method"] = P.value(_choice, "sweep.method", sweep.get("method", "soe"), METHODS)
    for sec, tab in unused.items():
        if tab:
            P.add(sec, "not used by experiment = 'fopid_sweep'")


# ----------------------------------------------------------------------------------------- reading
#: largest scenario (or study) file read (bytes): far above any real one (the shipped ones are < 4 kB)
MAX_FILE_BYTES = 1 << 20
#: deepest nesting of arrays / inline tables in a TOML file ([[a]] headers count 2)
MAX_NESTING = 32
#: most digits of one number in a TOML file (a float carries 17 significant ones)
MAX_DIGITS = 100
#: the token scan of :func:`check_toml_text`: strings and comments (skipped), brackets, digit runs
_TOKENS = re.compile("|".join((
    r'"""(?:[^"\\]|\\.|"(?!""))*"""',     # multi-line basic string
    r"'''(?:[^']|'(?!''))*'''",            # multi-line literal string
    r'"(?:[^"\\\n]|\\.)*"',              # basic string
    r"'[^'\n]*'",                        # literal string
    r"#[^\n]*",                          # comment
    r"[\[\]{}]",                         # brackets
    r"[0-9][0-9_]*")))                   # a run of digits
#: where tomllib says its error is
_TOML_WHERE = re.compile(r"\s*\(at line (\d+), column (\d+)\)$|\s*\(at end of document\)$")


def _line_col(text: str, pos: int) -> tuple[int, int]:
    line = text.count("\n", 0, pos) + 1
    return line, pos - (text.rfind("\n", 0, pos) + 1) + 1


def check_toml_text(name: str, text: str, error: type = ScenarioError) -> None:
    """``error`` (one line: file, line, column) when the text nests arrays / inline tables deeper
    than MAX_NESTING or holds a number of more than MAX_DIGITS digits: checked on the text, before
    tomllib parses it (which would raise RecursionError or ValueError)."""
    depth = 0
    for m in _TOKENS.finditer(text):
        tok = m.group()
        c = tok[0]
        if c in "[{":
            depth += 1
            if depth > MAX_NESTING:
                line, col = _line_col(text, m.start())
                raise error(f"{name}: line {line}, column {col}: arrays or inline tables nested deeper than "
                            f"{MAX_NESTING} levels")
        elif c in "]}":
            depth = max(0, depth - 1)
        elif c.isdigit() and len(tok) > MAX_DIGITS and sum(ch.isdigit() for ch in tok) > MAX_DIGITS:
            line, col = _line_col(text, m.start())
            raise error(f"{name}: line {line}, column {col}: a number of {sum(ch.isdigit() for ch in tok)} "
                        f"digits (at most {MAX_DIGITS})")


def read_toml(path: "str | os.PathLike", error: type = ScenarioError, what: str = "scenario",
              limit: int = MAX_FILE_BYTES) -> dict:
    """The TOML table of the file ``path``, read safely; every problem is one ``error`` line naming
    the file (and the line and column where there is one):

    * only a regular file is read (a folder, a FIFO, a device, a symlink to one: refused before any
      read, the file opened without blocking), of at most ``limit`` bytes;
    * UTF-8 text without a byte order mark (a BOM is named as such), no NUL;
    * arrays / inline tables nested at most MAX_NESTING deep and numbers of at most MAX_DIGITS
      digits (checked on the text, before the parse);
    * TOML syntax errors: ``<file>: line L, column C: invalid TOML: <what>``.
    """
    import stat
    path = Path(path)
    name = path.name or str(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what} file (.toml)") from None
    except OSError as exc:
        raise error(f"{path}: cannot be read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise error(f"{path}: is a folder, not a {what} file (.toml)")
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else
                    "a character device" if stat.S_ISCHR(st.st_mode) else
                    "a block device" if stat.S_ISBLK(st.st_mode) else
                    "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise error(f"{path}: is {kind}, not a regular {what} file: not read")
        if st.st_size > limit:
            raise error(f"{path}: {st.st_size} bytes, larger than a {what} file can be ({limit} bytes)")
        chunks, size = [], 0
        while size <= limit:
            try:
                chunk = os.read(fd, limit + 1 - size)
            except BlockingIOError:   # pragma: no cover  (a regular file does not block)
                continue
            except OSError as exc:
                raise error(f"{path}: cannot be read: {exc.strerror or exc}") from None
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        data = b"".join(chunks)
    finally:
        os.close(fd)
    if len(data) > limit:   # grown while read
        raise error(f"{path}: larger than a {what} file can be ({limit} bytes)")
    return parse_toml(data, name, error)


def parse_toml(data: bytes, name: str, error: type = ScenarioError) -> dict:
    """The TOML table of ``data`` (the bytes of the file ``name``): see :func:`read_toml`."""
    boms = {b"\xef\xbb\xbf": "a UTF-8", b"\xff\xfe": "a UTF-16", b"\xfe\xff": "a UTF-16"}
    for bom, kind in boms.items():
        if data.startswith(bom):
            raise error(f"{name}: line 1, column 1: starts with {kind} byte order mark (BOM); save it as "
                        "UTF-8 without a BOM")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line, col = _line_col(data.decode("utf-8", "replace"), exc.start)
        raise error(f"{name}: not UTF-8 text (byte {exc.start}, line {line}, column {col}: {exc.reason})") from None
    nul = text.find("\0")
    if nul >= 0:
        line, col = _line_col(text, nul)
        raise error(f"{name}: line {line}, column {col}: a NUL character (not a text file)")
    check_toml_text(name, text, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = _TOML_WHERE.search(msg)
        head = name
        if m and m.group(1):
            head = f"{name}: line {m.group(1)}, column {m.group(2)}"
        elif m:
            head = f"{name}: at the end of the file"
        msg = msg[:m.start()] if m else msg
        raise error(f"{head}: invalid TOML: {_short(msg, 200, text=True)}") from None
    except RecursionError:   # pragma: no cover  (check_toml_text bounds the nesting first)
        raise error(f"{name}: nested too deep to be read") from None
    except ValueError as exc:   # pragma: no cover  (a number tomllib cannot convert)
        raise error(f"{name}: invalid TOML: {_short(' '.join(str(exc).split()), 200, text=True)}") from None


def load_scenario(spec: "str | os.PathLike | dict | Scenario", overrides: dict | None = None,
                  variant: str | None = None) -> Scenario:
    """Load and validate a scenario from a path, a name in :func:`scenarios_dir` or a dict.

    ``variant``: one of its [[variants]], applied first; a name may carry it after a colon:
    "two_link_fractional:kappa_minus". ``overrides``: dotted keys applied then ({"plant.kappa":
    -0.1, ...}). The result is validated once (the file alone is validated again only to report a
    problem); a Scenario given is returned as it is, or derived with one validation.
    """
    if isinstance(spec, Scenario):
        return spec.derived(variant, overrides)
    if isinstance(spec, dict):
        return _resolved(spec, None, variant, overrides)
    text = os.fspath(spec)
    if isinstance(text, bytes) or "\0" in text or len(text) > 4096:
        raise ScenarioError(f"scenario {_short(text)}: not a scenario name or path")
    path = Path(text)
    from fobiped_fmu.resources import is_path, named_file   # a bare NAME:VARIANT never looks at the working folder
    if not path.suffix == ".toml" and ":" in text and not (is_path(text) and path.exists()):
        text, named = text.split(":", 1)
        if variant and named != variant:
            raise ScenarioError(f"scenario {spec!r}: variant {named!r} in the name and variant = {variant!r}")
        variant = named
    path = named_file(text, scenarios_dir(), list_scenarios, "scenario", ScenarioError)
    data = read_toml(path, ScenarioError, "scenario")
    return _resolved(data, str(path), variant, overrides)


def _resolved(data: dict, source: str | None, variant: str | None, overrides: dict | None) -> Scenario:
    """The Scenario of the source dict ``data`` with ``variant``, then ``overrides``, applied, as
    Scenario.derived gives it, with one validation: of the result. Only when that fails (or the
    variant cannot be read off ``data``) is ``data`` validated alone, so that a problem of the file,
    of the variant or of the overrides is reported as such."""
    if not variant and not overrides:
        return _from_dict(data, source)
    raw, where = data, ""
    if variant:
        found = [v for v in data.get("variants", ()) if isinstance(v, dict) and v.get("name") == variant] \
            if isinstance(data, dict) and isinstance(data.get("variants"), list) else []
        ov = found[0].get("overrides", {}) if len(found) == 1 else None
        if not isinstance(ov, dict) or not isinstance(data.get("name"), str) or not data["name"]:
            return _from_dict(data, source).derived(variant, overrides)   # reports what is wrong
        raw = overridden({k: x for k, x in data.items() if k != "variants"}, ov)
        raw["name"] = f"{data['name']}:{variant}"
    try:
        return _from_dict(overridden(raw, overrides or {}), source, of_variant=bool(variant))
    except ScenarioError:
        _from_dict(data, source).derived(variant, overrides)   # error path: names the file's, the variant's problem
        raise


def resolve_scenario(scenario, overrides: dict | None = None, variant: str | None = None) -> Scenario:
    """Scenario object from a name/path/dict/Scenario, with a variant and overrides applied: the
    one resolution of a public entry point (validated once, see load_scenario)."""
    return load_scenario(scenario, overrides, variant)


def require_scenario(value, where: str) -> Scenario:
    """``value`` when it is a Scenario, else a TypeError naming what was passed: the functions
    inside the package take a resolved Scenario (names, paths and dicts are resolved once, by the
    public entry points, with :func:`resolve_scenario`)."""
    if not isinstance(value, Scenario):
        raise TypeError(f"{where}: expected a Scenario (resolve a name, path or dict once with "
                        f"fobiped_fmu.scenario.resolve_scenario), got {type(value).__name__} {_short(value)}")
    return value


def require_closed_loop(value, where: str = "") -> Scenario:
    """``value`` (a Scenario, see :func:`require_scenario`) when it is a closed-loop experiment,
    else a ScenarioError: the one closed-loop check of every closed-loop path."""
    sc = require_scenario(value, where or "closed loop")
    if sc.experiment != "closed_loop":
        hint = "; run it with fobiped_fmu.loop.reference.run_fopid_sweep" if sc.experiment == "fopid_sweep" else ""
        raise ScenarioError(f"{where + ': ' if where else ''}scenario {sc.name!r} is a {sc.experiment!r} "
                            f"experiment, not a closed loop{hint}")
    return sc


def _short(value, width: int = 80, text: bool = False) -> str:
    """repr(value) (``text``: the str value as it is) cut to ``width`` characters: a message stays
    one short line."""
    shown = value if text else repr(value)
    return shown if len(shown) <= width else shown[:width - 3] + "..."


__all__ = ["Scenario", "Disturbance", "Variant", "load_scenario", "read_toml", "parse_toml", "check_toml_text", "resolve_scenario", "require_scenario",
           "require_closed_loop", "list_scenarios", "scenarios_dir"]
