"""PlantModelExchange: a HybridPlant as an FMI 3.0 Model Exchange FMU (pythonfmu3), docs/equations.md §1.

The importer integrates; the FMU evaluates the plant core (fobiped_fmu.blocks.plant.HybridPlant, the
same object the co-simulation FMU steps):

* continuous states x = (q[1..n], p[1..n]) (outputs), derivatives ``der(q[i])``, ``der(p[i])``
  = ``HybridPlant.dynamics(x, B tau + d_ext)`` (kappa model error included); zero once fallen.
* event indicators (ModelStructure/EventIndicator, in this order):

      impact_indicator = max(h(q), min_swing_ahead - ahead(q))
      fall_indicator   = hip height - fall_height

  h is the guard (``HybridPlant.guard``: swing-foot height), ahead the swing foot's distance ahead
  of the stance foot along the ground. The guard alone is also zero at the mid-stance scuff (feet
  side by side) and right after every impact (both feet down): an indicator equal to h would
  stop the integrator there for nothing, and at h = 0 just after an impact it could chatter.
  impact_indicator is continuous, positive whenever the swing foot is behind or beside the
  stance foot (ahead < min_swing_ahead) and has the sign of h once the swing foot is ahead, so it
  crosses zero exactly where HybridPlant looks for impacts (h falling through 0 with the foot
  ahead). It can also cross zero if the foot is under the ground when it passes the ahead
  threshold; that zero is not on the guard (h < min_swing_ahead - ahead there) and is ignored.
* ``update_discrete_states`` (event mode): the impact map is applied iff the event is on the
  guard branch of impact_indicator (h >= min_swing_ahead - ahead, indicator <= EVENT_TOLERANCE)
  and ``HybridPlant.is_impact(x)`` holds (foot ahead and moving down); then
  ``HybridPlant.apply_impact(t)`` does reset_map and the bookkeeping (impact_count,
  last_impact_time, stance_leg, foot position, impulses) and valuesOfContinuousStatesChanged is
  reported. Otherwise the state is left alone. A fall (fall_indicator through 0, a body point
  under the ground or a non-finite state, checked as in HybridPlant) sets ``fallen``, logs a
  warning and asks the importer to terminate.

Parameters, inputs and outputs are those of the co-simulation plant (same names, units and
defaults: fobiped_fmu.fmi.factories.PlantFactory), except ``substep`` (the RK4 substep of the
co-simulation plant: here the importer's solver integrates). Types: Real -> Float64, Integer ->
Int32. Outputs are ``initial="calculated"`` (from the parameters at initialisation).

Errors (pythonfmu3 0.3.4's binary turns every Python exception into fmi3Fatal and has no other
error status): an invalid parameter (outside its range at the setter, docs/ranges.md; or refused by
the core at exitInitializationMode), an input value non-finite or outside its port's range, a
non-finite continuous state, a fixed parameter changed after initialisation: logged with status fmi3Error
naming the variable and value, then the call returns fmi3Fatal. The binary's double release after
an exception is compensated (fobiped_fmu.fmi.compat.balance_fatal: the host survives freeing the
instance). pythonfmu3 imports the script module once per process (no re-execution per instance,
so no globals refcount bug: docs/model-exchange.md gives the measurement).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pythonfmu3 import (Boolean, Fmi3Causality, Fmi3Initial, Fmi3SlaveBase, Fmi3Status, Fmi3Variability,
                        Float64, Int32, ModelExchange, String, Unit)
from pythonfmu3.default_experiment import DefaultExperiment

from fobiped_fmu.blocks.core import to_jsonable
from fobiped_fmu.errors import InputError, StateError
from fobiped_fmu.fmi import compat
from fobiped_fmu.fmi.compat import binary_call, guarded
from fobiped_fmu.fmi.description import bounds
from fobiped_fmu.fmi.params import DEFAULT_EXPERIMENT, ParameterTable, real_accessors
from fobiped_fmu.fmi.state import check_state_document, state_document
from fobiped_fmu.fmi.factories import PlantFactory

#: |impact_indicator| (m) below which an event is taken to be on the guard (see module docstring)
EVENT_TOLERANCE = 1e-9
_KIND = {"Real": Float64, "Integer": Int32, "Boolean": Boolean, "String": String}
#: co-simulation plant parameters that have no meaning in Model Exchange
SKIP_PARAMETERS = ("substep",)
compat.require("pythonfmu3")  # the workarounds (fobiped_fmu.fmi.compat) were measured on 0.3.4 only


def _with_bounds(var, attrs: dict) -> None:
    """Write ``attrs`` (min/max) on the variable's element of the model description."""
    if not attrs:
        return
    to_xml = var.to_xml

    def with_bounds():
        node = to_xml()
        for key, text in attrs.items():
            node.set(key, text)
        return node

    var.to_xml = with_bounds


@dataclass
class UpdateResult:
    """What fmi3UpdateDiscreteStates returns, with the attribute names pythonfmu3 0.3.4's binary
    reads (its own Fmi3UpdateDiscreteStatesResult spells two of them differently, so they would
    never reach the importer)."""

    discreteStatesNeedUpdate: bool = False
    terminateSimulation: bool = False
    nominalContinuousStatesChanged: bool = False
    valuesOfContinuousStatesChanged: bool = False
    nextEventTimeDefined: bool = False
    nextEventTime: float = 0.0


class PlantModelExchange(Fmi3SlaveBase, ModelExchange):
    """Base of the Model Exchange plant FMUs; subclasses set ``robot`` and a docstring."""

    robot: ClassVar[str] = ""

    # Float64 accessors also serve Int32/Boolean scalars (hosts reading all as Real, fmi.params)
    get_float64, set_float64 = real_accessors(Fmi3SlaveBase, "get_float64", "set_float64", Fmi3Status.error)
    set_int32 = guarded(Fmi3SlaveBase, "set_int32")
    set_boolean = guarded(Fmi3SlaveBase, "set_boolean")
    set_string = guarded(Fmi3SlaveBase, "set_string")
    get_int32 = guarded(Fmi3SlaveBase, "get_int32")
    get_boolean = guarded(Fmi3SlaveBase, "get_boolean")
    get_string = guarded(Fmi3SlaveBase, "get_string")

    # ------------------------------------------------------------------ construction (cheap, no I/O)
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        compat.release_holder_at_exit(self.resources)  # bug 5: the binary's exit-time double release
        from fobiped_fmu import __version__

        self.time = 0.0
        self.author = "fobiped_fmu"
        self.license = "MIT"
        self.version = __version__
        doc = (type(self).__doc__ or "").strip().splitlines()
        self.description = doc[0] if doc else type(self).__name__
        self.default_experiment = DefaultExperiment(**DEFAULT_EXPERIMENT, tolerance=1e-6)
        if not self.robot:
            raise TypeError(f"{type(self).__name__}: class attribute 'robot' is not set")
        self._factory = PlantFactory(self.robot)
        self._core = self._factory.build({})
        self._core_overrides: dict[str, Any] = {}
        self._params = [s for s in self._factory.parameters(self._core) if s.name not in SKIP_PARAMETERS]
        self._inputs = list(self._core.input_ports())
        self._outputs = list(self._core.output_ports())
        model = self._core.model
        self._n, self._m = model.n, model.m
        self._values: dict[str, Any] = {}
        self._x = self._state_of_core()
        self._dirty = False           # core outputs out of date with self._x
        self._initialized = False
        self._fallen_logged = False
        self._units: set[str] = set()
        self._register_all()
        self._table = ParameterTable(self._params, lambda name: name)  # the values by name (fmi.params)
        self.register_units([Unit(name=u) for u in sorted(self._units)])

    def _state_of_core(self) -> np.ndarray:
        out = self._core.outputs
        return np.concatenate([out["q"], out["p"]]).astype(float)

    def _reg(self, var, unit: str = "", event: bool = False, rng=None):
        if rng is not None and isinstance(var, (Float64, Int32)):   # FMI min/max (fmi.description.bounds)
            _with_bounds(var, bounds(rng, integer=isinstance(var, Int32)))
        if unit and isinstance(var, Float64):
            var.unit = unit
            self._units.add(unit)
        self.register_variable(var, nested=False, has_event_indicator=event)
        return var.value_reference

    def _register_all(self):
        n = self._n
        C, V, I = Fmi3Causality, Fmi3Variability, Fmi3Initial
        self._reg(Float64("time", causality=C.independent, variability=V.continuous,
                          description="simulation time", getter=lambda: self.time), "s")
        ports = {p.name: p for p in self._outputs}
        self._out_names: list[tuple[str, int | None, str]] = []  # (fmi name, index, port)
        # continuous states q, p (outputs) and their derivatives
        state_vr = []
        for pname in ("q", "p"):
            port = ports[pname]
            for i, name in enumerate(port.element_names()):
                vr = self._reg(Float64(name, causality=C.output, variability=V.continuous, initial=I.calculated,
                                       description=port.description,
                                       getter=lambda k=len(state_vr): float(self._x[k])), port.unit)
                state_vr.append(vr)
        der_units = {"q": "rad/s", "p": "N.m"}
        for k, vr in enumerate(state_vr):
            pname, i = ("q", k) if k < n else ("p", k - n)
            self._reg(Float64(f"der({pname}[{i + 1}])", causality=C.local, variability=V.continuous,
                              derivative=vr, description=f"time derivative of {pname}[{i + 1}]",
                              getter=lambda k=k: float(self._derivatives()[k])), der_units[pname])
        # event indicators
        self._reg(Float64("impact_indicator", causality=C.local, variability=V.continuous,
                          description="max(guard, min_swing_ahead - swing foot ahead): crosses 0 at impacts",
                          getter=lambda: float(self._indicators()[0])), "m", event=True)
        self._reg(Float64("fall_indicator", causality=C.local, variability=V.continuous,
                          description="hip height - fall_height: crosses 0 when the robot falls",
                          getter=lambda: float(self._indicators()[1])), "m", event=True)
        # inputs
        for port in self._inputs:
            for name in port.element_names():
                self._values[name] = float(port.start or 0.0)
                self._reg(Float64(name, causality=C.input, variability=V.continuous, start=0.0,
                                  description=port.description, getter=lambda nm=name: self._values[nm],
                                  setter=self._input_setter(name, port.range)), port.unit, rng=port.range)
        # the other outputs of the co-simulation plant
        for port in self._outputs:
            if port.name in ("q", "p"):
                continue
            if port.kind == "Real":
                var = V.discrete if port.name in ("last_impact_time", "foot_x", "foot_y", "impulse_n",
                                                  "impulse_t") else V.continuous
            else:
                var = V.discrete
            for name in port.element_names():
                cls = _KIND[port.kind]
                self._reg(cls(name, causality=C.output, variability=var, initial=I.calculated,
                              description=port.description, getter=lambda nm=name: self._output(nm)),
                          port.unit if port.kind == "Real" else "")
        # parameters
        for spec in self._params:
            var = V.tunable if spec.tunable else V.fixed
            for name, v in zip(spec.element_names(), spec.flat_default()):
                self._values[name] = v
                cls = _KIND[spec.kind]
                self._reg(cls(name, causality=C.parameter, variability=var, initial=I.exact, start=v,
                              description=spec.description or None,
                              getter=lambda nm=name: self._values[nm], setter=self._param_setter(spec, name)),
                          spec.unit if spec.kind == "Real" else "", rng=spec.range)

    # ------------------------------------------------------------------ setters
    def _label(self) -> str:
        return f"{type(self).__name__} ({self.instance_name})"

    def _error(self, msg: str, exc_type=InputError):
        self.log(f"{self._label()}: {msg}", Fmi3Status.error)
        raise exc_type(msg)

    def _input_setter(self, name: str, rng=None):
        """A non-finite value or one outside the port's range (docs/ranges.md) is refused, the
        value not taken (an error line naming it, then fmi3Fatal: no step to refuse in ME)."""
        def setter(value):
            v = float(value)
            if not math.isfinite(v):
                self._error(f"non-finite input: {name} = {v!r}")
            if rng is not None and not rng.contains(v):
                self._error(f"input {name} = {v!r} is outside {rng.text()}" + (f" ({rng.why})" if rng.why else ""))
            self._values[name] = v

        return setter

    def _param_setter(self, spec, name: str):
        """fmi.params.ParameterTable.setter on ``_values[name]`` (the same checks and message as
        the co-simulation FMUs)."""
        return ParameterTable.setter(self._values, name, spec, name, lambda: self._initialized,
                                     lambda msg: self.log(f"{self._label()}: {msg}", Fmi3Status.error))

    # ------------------------------------------------------------------ core <-> values
    def _force(self) -> np.ndarray:
        model = self._core.model
        tau = np.array([self._values[f"tau[{j}]"] for j in range(1, self._m + 1)])
        d = np.array([self._values[f"d_ext[{i}]"] for i in range(1, self._n + 1)])
        return model.B @ tau + d

    def _derivatives(self) -> np.ndarray:
        if self._core.outputs["fallen"]:
            return np.zeros(2 * self._n)
        return self._core.dynamics(self._x, self._force())

    def _indicators(self) -> list[float]:
        core = self._core
        model = core.model
        q = self._x[: self._n]
        h, ahead = model.contact_fast(q.tolist())
        z_impact = max(h, core.params.min_swing_ahead - ahead)
        z_fall = core.hip_margin(self._x.tolist())   # the co-simulation plant's fall test
        return [float(z_impact), float(z_fall)]

    def _sync(self) -> None:
        """Bring the core's outputs to self._x: a pure function of the state set (no fall check,
        no discrete change; those happen in update_discrete_states, i.e. Event Mode only)."""
        if self._dirty:
            self._core.set_continuous_state(self._x, check_fall=False)
            self._dirty = False

    def _output(self, name: str):
        self._sync()
        base, _, idx = name.partition("[")
        value = self._core.outputs[base]
        if idx:
            value = value[int(idx[:-1]) - 1]
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        if isinstance(value, (int, np.integer)):
            return int(value)
        return float(value)

    def parameter_values(self) -> dict[str, Any]:
        return self._table.values(self._values)

    # ------------------------------------------------------------------ FMI calls
    @binary_call
    def exit_initialization_mode(self):
        try:
            overrides = self._table.changed(self._values)
            if overrides != self._core_overrides or self._initialized:
                self._core = self._factory.build(overrides)
                self._core_overrides = overrides
            else:
                self._core.reset()
            self._x = self._state_of_core()
            self._dirty = False
            self._initialized = True
            self._fallen_logged = False
        except Exception as exc:
            self.log(f"{self._label()} exit_initialization_mode: {type(exc).__name__}: {exc}", Fmi3Status.error)
            raise

    @binary_call
    def get_continuous_states(self) -> list[float]:
        return self._x.tolist()

    @binary_call
    def set_continuous_states(self, values: list[float]):
        x = np.array(values, dtype=float)
        if x.shape != (2 * self._n,) or not np.all(np.isfinite(x)):
            self.log(f"{self._label()}: bad continuous state {values!r} (expected {2 * self._n} finite values)",
                     Fmi3Status.error)
            raise StateError(f"bad continuous state {values!r}")
        if not self._core.outputs["fallen"]:
            self._x = x
            self._dirty = True

    def get_number_of_continuous_states(self) -> int:
        return 2 * self._n

    @binary_call
    def get_continuous_state_derivatives(self) -> list[float]:
        return self._derivatives().tolist()

    def get_nominals_of_continuous_states(self, size: int) -> list[float]:
        return [1.0] * size

    @binary_call
    def get_event_indicators(self) -> list[float]:
        return self._indicators()

    def get_number_of_event_indicators(self) -> int:
        return 2

    @binary_call
    def update_discrete_states(self) -> UpdateResult:
        """Event Mode: the only place where a discrete state (fallen, impact bookkeeping) changes."""
        res = UpdateResult()
        core = self._core
        core.set_continuous_state(self._x)  # the fall check (latches fallen)
        self._dirty = False
        if not core.outputs["fallen"]:
            q = self._x[: self._n]
            h, ahead = core.model.contact_fast(q.tolist())
            c = core.params.min_swing_ahead
            on_guard = h >= c - ahead and max(h, c - ahead) <= EVENT_TOLERANCE
            if on_guard and core.is_impact(self._x):
                self._x = core.apply_impact(self.time)
                res.valuesOfContinuousStatesChanged = True
        if core.outputs["fallen"]:
            self._x = self._state_of_core()
            if not self._fallen_logged:
                self._fallen_logged = True
                self.log(f"{self._label()}: the robot has fallen by t = {self.time!r}: {core.fall_reason}",
                         Fmi3Status.warning)
            res.terminateSimulation = True
        return res

    @binary_call
    def terminate(self):
        pass

    @binary_call
    def set_time(self, time: float):
        self.time = float(time)

    @binary_call
    def setup_experiment(self, *args):
        Fmi3SlaveBase.setup_experiment(self, *args)

    @binary_call
    def enter_initialization_mode(self):
        Fmi3SlaveBase.enter_initialization_mode(self)

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        """JSON bytes (never raises: called on the class, see fobiped_fmu.fmi.compat, bug 3)."""
        return compat.encode_state(state, lambda st: st)

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        """The JSON document or a compat.InvalidState that _set_fmu_state rejects (never raises)."""
        return compat.decode_state(state)

    # ------------------------------------------------------------------ FMU state
    @binary_call
    def _get_fmu_state(self) -> dict:
        self._sync()
        state = state_document(type(self).__name__, dict(self._values), self._initialized, self._fallen_logged,
                               self._core_overrides, to_jsonable(self._core.get_state()),
                               time=self.time, x=self._x.tolist())
        return json.loads(json.dumps(state))

    @binary_call
    def _set_fmu_state(self, state: dict):
        try:
            state = check_state_document(state, type(self).__name__)
            self._values.update(json.loads(json.dumps(state["values"])))
            self._core, self._core_overrides = self._table.core_for(self._values, self._factory.build, self._core,
                                                                    self._core_overrides)
            self._core.set_state(json.loads(json.dumps(state["core"])))
            self._x = np.array(state["x"], dtype=float)
            self._dirty = False
            self.time = float(state["time"])
            self._initialized = bool(state["initialized"])
            self._fallen_logged = bool(state["fallen_logged"])
        except Exception as exc:
            self.log(f"{self._label()} set_fmu_state: {type(exc).__name__}: {exc}", Fmi3Status.error)
            raise
