"""One pythonfmu base that turns any block core into an FMI 2.0 co-simulation slave.

Every FMU script in ``fmus/`` is a few lines: a subclass of :class:`CoreSlave` whose ``factory``
names the core and its fixed dimensions/robot (see :mod:`fobiped_fmu.fmi.factories`). Everything
else comes from the core itself (docs/architecture.md, "The Core protocol"):

* **variables** from the core's Port tables: a port ``q`` of size n becomes ``q[1]`` .. ``q[n]``
  (causality input/output, unit and description from the Port). Real inputs are continuous,
  Integer/Boolean ones discrete; every output is ``initial="calculated"`` (no start value: it is
  computed in Initialization Mode, see ModelStructure below) and Integer/Boolean outputs are
  ``variability="discrete"``.
* **parameters** from the fields of the core's parameter dataclass(es): floats -> Real, ints ->
  Integer, bools -> Integer 0/1 (min 0, max 1; every host reads a number), the enumerated strings
  ``method``, ``memory_policy`` -> Integer codes (fmi.params.ENUMERATIONS); a field marked
  ``metadata={"fmi": False}`` (RabbitGait's ``gait_file``) is no FMI parameter; a vector field
  ``q0`` of length n -> ``q0[1]`` .. ``q0[n]``; an (r, c) matrix -> ``K[i,j]``. Units and
  descriptions come from the field metadata (``unit``, ``description``) or the factory's table.
  Parameters are ``variability="fixed"`` (set before ``exit_initialization_mode``) unless the
  factory lists them as tunable; a tunable parameter changed between steps rebuilds the core with
  the new values and carries its state over (``get_state``/``set_state``).
* **ModelStructure**: each output's ``dependencies`` are the input scalars named by the core's
  ``feedthrough`` table (empty for integrating blocks), so a master can derive its Gauss-Seidel
  order. Every output is listed in ``InitialUnknowns``: in Initialization Mode a sampled block's
  outputs are its step-0 evaluation from the inputs set so far (``_initial_outputs``; dependencies:
  the same inputs and the parameters), an integrating block's its initial outputs for the
  parameters set so far (dependencies: the parameters only), so a master that propagates initial
  values starts from a consistent loop.
* **FMU state** (``canGetAndSetFMUstate``/``canSerializeFMUstate``): the core's ``get_state()``
  (fractional histories, integrators, plant solver state) plus every variable's value, as JSON.

Semantics: ``exit_initialization_mode`` (re)builds the core from the parameter values and writes
``core.outputs``; ``do_step(t, h)`` reads the inputs into the core's input dict, calls
``core.step(t, h, inputs)`` and writes the returned outputs.

Errors (measured with pythonfmu 0.7.0 + fmpy 0.3.32): pythonfmu's binary turns *any* Python
exception into fmi2Fatal; the only other non-OK status Python can produce is fmi2Discard (do_step
returning False). Hence:

* every parameter setter checks the value against the parameter's range (``ParamSpec.range``,
  from the core's ``RANGES``; docs/ranges.md), before and after initialisation: a value outside
  (NaN included) is logged with status fmi2Error naming the variable and value, is not taken, and
  the call raises (fmi2Fatal; the instance stays usable). ``fmi2SetReal`` on an Integer variable
  checks that the value is whole and inside the 32-bit range the same way.
* ``do_step`` never raises. Every input is checked against its port's range before the core runs
  (``non-finite input: s[2] = nan``; ``input p[1] = 1e+300 is outside |x| <= 1e+06 (...)``), a
  tunable parameter changed since the last step is applied by rebuilding the core, and every
  output is checked after the step (``non-finite output: tau[1] = nan``). Any problem, an error
  inside the core included, is one fmi2Error log line naming the variables and values, and the
  step returns fmi2Discard with the instance as it was before the step: the core is rolled back
  to a checkpoint taken before it (``blocks.core.checkpoint``, much cheaper than ``get_state``)
  and the outputs to their previous values. The next step with valid inputs and parameters
  succeeds (the host fixes the value and retries). Only a half-set FMU state (``set_fmu_state``
  failing midway) refuses every step until a good state is set.
* ``exit_initialization_mode`` with parameters the core refuses together (``Kp = -1.0 is not
  positive definite``) logs the same way and raises, which pythonfmu reports as fmi2Fatal (the
  only way to fail that call); the instance stays alive and the host process survives (tested).
* a fallen robot (plant output ``fallen``) is logged once with status fmi2Warning and the reason.
"""

from __future__ import annotations

import math
import pickle
import sys
from typing import Any, ClassVar

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.variables import Boolean, Integer, Real, String

from fobiped_fmu.blocks.core import TIME as _TIME, Port, checkpoint, rollback
from fobiped_fmu.errors import AccessError, FobipedError, InputError, ParameterError, StateError
from fobiped_fmu.fmi import compat
from fobiped_fmu.fmi.description import add_structure
from fobiped_fmu.fmi.params import CAST, DEFAULT_EXPERIMENT, ParameterTable, ParamSpec, real_to
from fobiped_fmu.fmi.state import Snapshot, check_state_document
from fobiped_fmu.fmi.params import same_values as _same
from fobiped_fmu.fmi.compat import balance_fatal, binary_call, pin_script_globals  # noqa: F401  (FMU scripts call base.pin_script_globals)

#: the resource file of start values an FMU copy carries (fobiped_fmu.fmi.starts)
STARTS_FILE = "starts.json"
_KIND_CLASS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
compat.require("pythonfmu")  # every workaround here was measured on pythonfmu 0.7.0's binary only


def _fast_getter(kind: str):
    """get_real/get_integer/get_boolean/get_string: one list of the stored values.

    The values live in ``self._v`` (index = value reference), already of the variable's type, so
    a request for variables of that type is one list comprehension; anything else (a value
    reference of another type or unknown) is rejected naming it (:meth:`CoreSlave._check_access`).
    """

    def method(self, vrs):
        try:
            if self._in_init:
                self._initial_outputs()
            if self._vrs_of_kind[kind].issuperset(vrs):
                v = self._v
                return [v[i] for i in vrs]
            self._check_access(f"get{kind}", kind, vrs, setting=False)
            v = self._v   # get_real of Integer/Boolean scalars (hosts that read every variable as Real)
            return [float(v[i]) for i in vrs]
        except BaseException:
            balance_fatal(self)
            raise

    method.__name__ = f"get_{kind.lower()}"
    method.__doc__ = f"Fmi2Slave.get_{kind.lower()} on the flat value list (see _fast_getter)."
    return method


def _fast_setter(kind: str):
    """set_real/...: inputs of that type are stored directly (cast as before); parameters go
    through their setters; unknown references, other types and outputs are rejected, except that
    set_real also sets Integer/Boolean scalars from integral / any Reals (hosts that address every
    variable as Real; fmi.params.real_to)."""
    cast = CAST[kind]

    def method(self, vrs, values):
        try:
            if self._input_vrs_of_kind[kind].issuperset(vrs):
                v = self._v
                for i, x in zip(vrs, values):
                    v[i] = cast(x)
                return None
            vrs = list(vrs)
            self._check_access(f"set{kind}", kind, vrs, setting=True)
            for vr, x in zip(vrs, values):
                var = self.vars[vr]
                if kind == "Real" and self._casts[vr] is not float:
                    try:
                        x = real_to(var, x, vr)
                    except ParameterError as exc:   # an Integer out of range / not whole: one error line
                        self.log(f"{self._label()} fmi2SetReal: {exc}", Fmi2Status.error)
                        raise
                var.setter(x)
        except BaseException:
            balance_fatal(self)
            raise

    method.__name__ = f"set_{kind.lower()}"
    method.__doc__ = f"Fmi2Slave.set_{kind.lower()} on the flat value list (see _fast_setter)."
    return method


_F64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)
_BIG = sys.float_info.max


class NonFiniteOutput(FobipedError, ArithmeticError):
    """A step gave a non-finite output (do_step refuses it: Discard, the instance rolled back)."""


def _closed_bounds(rng) -> tuple[float, float]:
    """(lo, hi) such that ``lo <= x <= hi`` holds exactly for the finite x inside ``rng`` (None:
    any finite x); NaN and +-inf fail it (a Range allowing +inf: +inf passes)."""
    if rng is None:
        return -_BIG, _BIG
    lo = max(rng.lo, -_BIG) if not rng.lo_open else math.nextafter(rng.lo, math.inf)
    hi = min(rng.hi, _BIG) if not rng.hi_open else math.nextafter(rng.hi, -math.inf)
    return lo, (math.inf if rng.inf else hi)
_PY_TYPE = {"Real": float, "Integer": int, "Boolean": bool}


class CoreSlave(Fmi2Slave):
    """Base of every fobiped FMU: a thin wrapper around one block core (see module docstring).

    Subclasses set ``factory`` (a :class:`fobiped_fmu.fmi.factories.CoreFactory`) and a docstring
    (its first line is the FMU's description). The subclass name is the model identifier.

    Hot path: every variable's value sits in one flat list ``_v`` indexed by value reference (the
    pythonfmu variables' getters read it); ``get_*``/``set_*`` work on it directly, and each port
    is a precomputed slice of it (``_in_plan``/``_out_plan``), so a step builds no names.
    """

    factory: ClassVar[Any] = None
    #: step size of the step-0 evaluation in Initialization Mode (s): FMI 2.0 tells a slave its
    #: communication step only at the first doStep; the DefaultExperiment's and the scenarios' 1 ms
    INIT_STEP: ClassVar[float] = 1e-3
    author = "fobiped_fmu"
    license = "MIT"
    default_experiment = DefaultExperiment(**DEFAULT_EXPERIMENT)  # fobiped_fmu.fmi.params
    #: start values {variable name: value} of inputs (and parameters) other than the ports' and
    #: the parameters' defaults: the generated scripts carry the default loop's t0 values
    #: (fmi/default_starts.json); an FMU copy adds ``resources/starts.json`` (fobiped_fmu.fmi.starts),
    #: which wins. Registered as the variables' values, so the model description says the same.
    starts: ClassVar[dict] = {}

    # the variable accessors the binary calls: parameter setters may raise (fixed parameter changed)
    set_real = _fast_setter("Real")
    set_integer = _fast_setter("Integer")
    set_boolean = _fast_setter("Boolean")
    set_string = _fast_setter("String")
    get_real = _fast_getter("Real")
    get_integer = _fast_getter("Integer")
    get_boolean = _fast_getter("Boolean")
    get_string = _fast_getter("String")

    # -- construction (cheap: one default core, no I/O) -------------------------------------------
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        compat.release_holder_at_exit(self.resources)  # bug 5: the binary's exit-time double release
        from fobiped_fmu import __version__

        self.version = __version__
        doc = (type(self).__doc__ or "").strip().splitlines()
        self.description = doc[0] if doc else type(self).__name__
        if self.factory is None:
            raise TypeError(f"{type(self).__name__}: class attribute 'factory' is not set")
        self._core = self.factory.build({})
        self._core_overrides: dict[str, Any] = {}
        self._inputs: list[Port] = list(self._core.input_ports())
        self._outputs: list[Port] = list(self._core.output_ports())
        self._params: list[ParamSpec] = list(self.factory.parameters(self._core))
        self._v: list = []  # value of every variable, index = value reference (mutated in place only)
        self._vr: dict[str, int] = {}  # variable name -> value reference
        self._casts: list = []  # type of each variable (float, int, bool, str), by value reference
        self._vrs_of_kind: dict[str, set[int]] = {k: set() for k in _KIND_CLASS}
        self._input_vrs_of_kind: dict[str, set[int]] = {k: set() for k in _KIND_CLASS}
        self._initialized = False
        self._in_init = False        # between enter_ and exit_initialization_mode
        self._init_key = None        # inputs + parameters the initial outputs were computed from
        self._sampled = bool(any(getattr(self._core, "feedthrough", {}) .values()))
        self._params_dirty = False
        self._fallen_logged = False
        self._failed: str | None = None  # reason once a step failed inside the core
        self._terminated = False
        self._start_time = 0.0
        self._units: set[str] = set()
        self._starts = self._start_values()
        self._register_all()
        self._names = tuple(self._vr)  # by value reference (registration order)
        # the ranges of the inputs and parameters: FMI min/max in the model description (fmi.description)
        for rng, names in ([(p.range, p.element_names()) for p in self._inputs] +
                           [(s.range, s.element_names()) for s in self._params]):
            if rng is not None:
                for n in names:
                    self.vars[self._vr[n]]._fobiped_range = rng
        v_of = self._vr
        # per port: (name, first vr, end vr, size, kind, port)
        self._in_plan = [(p.name, v_of[p.element_names()[0]], v_of[p.element_names()[-1]] + 1, p.size,
                          p.kind == "Real", p.kind) for p in self._inputs]
        self._out_plan = [(p.name, v_of[p.element_names()[0]], v_of[p.element_names()[-1]] + 1, p.size,
                           _PY_TYPE[p.kind], p) for p in self._outputs]
        self._table = ParameterTable(self._params, v_of.__getitem__)  # values, changed, setters
        # the inputs are registered first (value references 0 .. n_in-1): one slice of _v holds
        # them all, checked for non-finite values with one sum and converted with one np.array
        self._n_in = sum(max(p.size, 1) for p in self._inputs)
        if sorted(v_of[n] for p in self._inputs for n in p.element_names()) != list(range(self._n_in)):
            raise StateError(f"{type(self).__name__}: inputs are not value references 0..{self._n_in - 1}")
        self._in_vectors = [(name, a, b) for name, a, b, size, real, _k in self._in_plan if size and real]
        self._in_others = [(name, a, b, size) for name, a, b, size, real, _k in self._in_plan
                           if not (size and real)]
        self._out_vectors = [(name, a, b, (size,), np.dtype({float: np.float64, bool: np.bool_, int: np.int64}[pt]), p)
                             for name, a, b, size, pt, p in self._out_plan if size]
        self._out_scalars = [(name, a, pt, p) for name, a, b, size, pt, p in self._out_plan if not size]
        self._fallen_vr = v_of.get("fallen")
        self._key_vrs = [v_of[n] for p in self._inputs for n in p.element_names()] + \
            self._table.keys
        # every input scalar's closed bounds for the fast check in _read_inputs (an open bound
        # moved one ulp inwards; no range: any finite value), its Range for the message
        self._in_ranges = [None] * self._n_in
        for p in self._inputs:
            for n in p.element_names():
                self._in_ranges[v_of[n]] = p.range
        self._in_bounds = [_closed_bounds(r) for r in self._in_ranges]
        # the outputs are registered right after the inputs: one slice of _v, checked after each step
        out_vrs = [v_of[n] for p in self._outputs for n in p.element_names()]
        self._out_a, self._out_b = (min(out_vrs), max(out_vrs) + 1) if out_vrs else (0, 0)
        if out_vrs and sorted(out_vrs) != list(range(self._out_a, self._out_b)):
            raise StateError(f"{type(self).__name__}: outputs are not consecutive value references")

    def _register(self, kind: str, name: str, start: Any, causality, variability, initial,
                  unit: str = "", description: str = "", setter=None, is_input: bool = False):
        vr = len(self._v)
        self._v.append(CAST[kind](start))
        self._casts.append(CAST[kind])
        v = self._v
        getter = (lambda i=vr: v[i])
        if setter is None:
            setter = (lambda x, i=vr, c=CAST[kind]: v.__setitem__(i, c(x)))
        var = _KIND_CLASS[kind](name, causality=causality, variability=variability, initial=initial,
                                description=description or None, getter=getter, setter=setter)
        self.register_variable(var, nested=False)
        if var.value_reference != vr:  # the flat list is indexed by value reference
            raise StateError(f"{type(self).__name__}: variable {name!r} got value reference "
                             f"{var.value_reference}, expected {vr}")
        self._vr[name] = vr
        self._vrs_of_kind[kind].add(vr)
        if is_input:
            self._input_vrs_of_kind[kind].add(vr)
        if unit and kind == "Real":
            self._units.add(unit)
            var._fobiped_unit = unit

    def _register_all(self):
        names = set()

        def unique(n):
            if n in names:
                raise ParameterError(f"{type(self).__name__}: variable name {n!r} is used twice")
            names.add(n)

        for port in self._inputs:
            var = Fmi2Variability.continuous if port.kind == "Real" else Fmi2Variability.discrete
            for n in port.element_names():
                unique(n)
                self._register(port.kind, n, self._starts.get(n, port.start), Fmi2Causality.input, var, None,
                               port.unit, port.description, is_input=True)
        out = self._core.outputs
        initial = Fmi2Initial.calculated   # computed in Initialization Mode (_initial_outputs)
        for port in self._outputs:
            var = Fmi2Variability.continuous if port.kind == "Real" else Fmi2Variability.discrete
            vals = self._port_values(port, out.get(port.name, port.start))
            for n, v in zip(port.element_names(), vals):
                unique(n)
                self._register(port.kind, n, v, Fmi2Causality.output, var, initial,
                               port.unit, port.description,
                               setter=lambda v, n=n: None)  # outputs are not settable by the host
        for spec in self._params:
            var = Fmi2Variability.tunable if spec.tunable else Fmi2Variability.fixed
            for n, v in zip(spec.element_names(), spec.flat_default()):
                unique(n)
                self._register(spec.kind, n, self._starts.get(n, v), Fmi2Causality.parameter, var, Fmi2Initial.exact,
                               spec.unit, spec.description,
                               setter=self._param_setter(spec, n, len(self._v)))
                if spec.boolean or spec.enum:   # codes: min/max in the description (fmi.description)
                    self.vars[self._vr[n]]._fobiped_codes = (0, 1 if spec.boolean else len(spec.enum) - 1)

        unknown = sorted(set(self._starts) - {v.name for v in self.vars.values() if v.causality != Fmi2Causality.output})
        if unknown:
            raise ParameterError(f"{type(self).__name__}: start values for {unknown}, which are not inputs or "
                                 "parameters of the FMU")

    def _start_values(self) -> dict:
        """The class's ``starts`` updated with ``<resources>/starts.json`` when the FMU carries one."""
        import json
        import os

        starts = dict(self.starts)
        path = os.path.join(self.resources, STARTS_FILE) if self.resources else None
        if path and os.path.isfile(path):
            with open(path, encoding="utf-8") as f:
                extra = json.load(f)
            if not isinstance(extra, dict):
                raise ParameterError(f"{type(self).__name__}: {STARTS_FILE} holds {type(extra).__name__}, "
                                     "not an object {variable name: value}")
            starts.update(extra)
        return starts

    def _check_access(self, call: str, kind: str, vrs, setting: bool) -> None:
        """Raise AccessError (after an error-status log) naming every value reference of ``vrs``
        that is unknown, not of ``kind`` or (``setting``) an output; return if none is."""
        bad = []
        kind_of = {float: "Real", int: "Integer", bool: "Boolean", str: "String"}
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                bad.append(f"unknown value reference {vr}")
            elif vr not in self._vrs_of_kind[kind] and not (kind == "Real" and self._casts[vr] in (int, bool)):
                bad.append(f"{var.name} (value reference {vr}) is {kind_of[self._casts[vr]]}, not {kind}")
            elif setting and var.causality == Fmi2Causality.output:
                bad.append(f"{var.name} (value reference {vr}) is an output: it cannot be set")
        if bad:
            msg = f"{self._label()} fmi2{call}: " + "; ".join(bad)
            self.log(msg, Fmi2Status.error)
            raise AccessError(msg)

    def _param_setter(self, spec: ParamSpec, name: str, vr: int):
        """fmi.params.ParameterTable.setter on ``_v[vr]``; a tunable one set after initialisation
        rebuilds the core at the next step."""
        return ParameterTable.setter(self._v, vr, spec, name, lambda: self._initialized,
                                     lambda msg: self.log(f"{self._label()}: {msg}", Fmi2Status.error), self._tuned)

    def _tuned(self):
        self._params_dirty = True

    # -- model description ------------------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = dict()):
        """pythonfmu's description plus units and the outputs' dependencies (fmi.description)."""
        return add_structure(super().to_xml(model_options), list(self.vars.values()), self._units,
                             self._inputs, self._outputs, dict(getattr(self._core, "feedthrough", {}) or {}),
                             self._sampled, type(self).__name__)

    # -- values <-> core --------------------------------------------------------------------------
    @staticmethod
    def _port_values(port: Port, value: Any) -> list:
        cast = CAST[port.kind]
        if port.size == 0:
            return [cast(np.asarray(value).reshape(()).item()) if np.ndim(value) else cast(value)]
        arr = np.asarray(value).ravel()
        if arr.size != port.size:
            raise StateError(f"output {port.name}: core returned {arr.size} values, expected {port.size}")
        return [cast(v) for v in arr.tolist()]

    def _write_outputs(self, out: dict):
        """Core outputs -> the flat value list (each port a precomputed slice)."""
        v = self._v
        try:
            for name, a, b, shape, dtype, port in self._out_vectors:
                val = out[name]
                if type(val) is np.ndarray and val.shape == shape and val.dtype is dtype:
                    v[a:b] = val.tolist()  # Python floats/ints/bools of the port's kind
                else:
                    v[a:b] = self._port_values(port, val)  # casts, checks the size
            for name, a, pytype, port in self._out_scalars:
                val = out[name]
                v[a] = val if type(val) is pytype else self._port_values(port, val)[0]
        except KeyError as exc:
            raise StateError(f"core returned no value for output {exc.args[0]!r}") from None

    def _read_inputs(self) -> dict:
        """The flat value list -> the core's input dict.

        Real vector ports are views of one fresh float array of every input scalar (made anew
        each step, so a core that keeps an input array keeps its own copy of that step's values);
        other vectors fresh numpy arrays, scalars the stored Python values.
        """
        v = self._v
        head = v[:self._n_in]
        for x, (lo, hi) in zip(head, self._in_bounds):
            if not lo <= x <= hi:   # NaN, +-inf, out of range: name them all
                self._check_inputs(head)
                break
        inputs = {}
        if self._in_vectors:
            arr = np.array(head, dtype=float)
            for name, a, b in self._in_vectors:
                inputs[name] = arr[a:b]
        for name, a, b, size in self._in_others:
            inputs[name] = np.array(v[a:b]) if size else v[a]
        return inputs

    def _check_inputs(self, head: list):
        """Raise InputError naming every input scalar (value reference 0 ..) that is non-finite or
        outside its port's range (one line)."""
        names = self._names
        nonfinite = [f"{names[i]} = {x!r}" for i, x in enumerate(head) if not math.isfinite(x)]
        outside = []
        for i, (x, rng) in enumerate(zip(head, self._in_ranges)):
            if math.isfinite(x) and rng is not None and not rng.contains(x):
                outside.append(f"{names[i]} = {x!r} is outside {rng.text()}" + (f" ({rng.why})" if rng.why else ""))
        parts = ([f"non-finite input: {', '.join(nonfinite)}"] if nonfinite else []) + \
            ([f"input {'; input '.join(outside)}"] if outside else [])
        if parts:
            raise InputError("; ".join(parts))

    def _check_outputs(self) -> None:
        """Raise NonFiniteOutput naming every non-finite output scalar the step wrote (one line)."""
        v, a = self._v, self._out_a
        bad = [f"{self._names[a + i]} = {x!r}" for i, x in enumerate(v[a:self._out_b])
               if isinstance(x, float) and not math.isfinite(x)]
        if bad:
            raise NonFiniteOutput(f"non-finite output: {', '.join(bad)}")

    def parameter_values(self) -> dict[str, Any]:
        """Current parameter values as ``{field: value}`` (the factory's build arguments)."""
        return self._table.values(self._v)

    def _build_core(self, carry_state: bool = False):
        overrides = self._table.changed(self._v)
        if _same(overrides, self._core_overrides) and not carry_state:
            self._core.reset()
            return
        state = self._core.get_state() if carry_state else None
        core = self.factory.build(overrides)
        if state is not None:
            core.set_state(state)
        self._core, self._core_overrides = core, overrides

    # -- FMI calls --------------------------------------------------------------------------------
    def _label(self) -> str:
        return f"{type(self).__name__} ({self.instance_name})"

    def _fail(self, where: str, exc: BaseException):
        self.log(f"{self._label()} {where}: {type(exc).__name__}: {exc}", Fmi2Status.error)

    def _misuse(self, call: str, why: str):
        """Reject a call made in the wrong state: error-status log, then StateError (-> Fatal)."""
        msg = f"{self._label()} {call}: {why}"
        self.log(msg, Fmi2Status.error)
        raise StateError(msg)

    @binary_call
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        if self._initialized or self._in_init:
            self._misuse("setup_experiment", "only allowed before enter_initialization_mode")
        self._start_time = float(start_time)

    @binary_call
    def enter_initialization_mode(self):
        if self._initialized or self._in_init:
            self._misuse("enter_initialization_mode", "already initialised (or in initialisation mode)")
        self._in_init = True
        self._init_key = None

    def _initial_outputs(self) -> None:
        """Initialization Mode: an integrating block's outputs are its initial outputs for the
        parameters set so far (a plant's q0, qdot0, ...); a sampled block's outputs are its step-0
        evaluation from the current inputs and parameters (``core.evaluate`` at t0 with h = INIT_STEP, nothing committed), so
        a master that propagates initial values starts from a consistent loop. Recomputed only when
        an input or a parameter changed. A failure (e.g. an invalid parameter, reported at
        exit_initialization_mode) leaves the previous values and is logged as a warning."""
        v = self._v
        key = tuple(v[i] for i in self._key_vrs)
        if key == self._init_key:
            return
        self._init_key = key
        try:
            from fobiped_fmu.blocks.core import evaluate
            self._build_core()
            if self._sampled:
                self._write_outputs(evaluate(self._core, self._start_time, self.INIT_STEP, self._read_inputs()))
            else:   # an integrating block: its initial state, from the parameters set so far
                self._write_outputs(self._core.outputs)
        except Exception as exc:
            self.log(f"{self._label()} initial outputs not computed: {type(exc).__name__}: {exc}",
                     Fmi2Status.warning)

    @binary_call
    def terminate(self):
        self._terminated = True

    @binary_call
    def exit_initialization_mode(self):
        if not self._in_init:
            self._misuse("exit_initialization_mode", "not in initialisation mode "
                         "(enter_initialization_mode was not called, or initialisation is over)")
        try:
            self._build_core()
            if self._sampled:
                self._init_key = None
                self._initial_outputs()   # evaluate() left the core as built: do_step samples t0
            else:
                self._write_outputs(self._core.outputs)
            self._initialized = True
            self._in_init = False
            self._params_dirty = False
            self._fallen_logged = False
            self._failed = None
        except BaseException as exc:
            self._fail("exit_initialization_mode", exc)
            raise

    @binary_call
    def do_step(self, current_time: float, step_size: float) -> bool:
        """One communication step; False (fmi2Discard) with one error-status log line on any problem.

        pythonfmu 0.7.0 turns every Python exception into fmi2Fatal, so do_step never raises: a
        refused step leaves the instance alive and as it was before the step, and the next step
        with valid values succeeds. Checked before the core runs: every input against its port's
        range (non-finite or outside: named), and a tunable parameter changed since the last step
        is applied by rebuilding the core (a failure is named; the old core stays, the rebuild is
        retried at the next step). After the step every output must be finite. An error inside the
        core or a non-finite output rolls the core back to its pre-step checkpoint
        (blocks.core.checkpoint) and the outputs to their pre-step values. Only a half-set FMU
        state (set_fmu_state failed midway) refuses every step until a good state is set.
        """
        where = f"do_step(t = {current_time!r}, h = {step_size!r})"
        if self._failed is not None:
            self.log(f"{self._label()} {where}: refused, the instance failed earlier: {self._failed}",
                     Fmi2Status.error)
            return False
        try:
            if not self._initialized:
                raise StateError("do_step called before exit_initialization_mode")
            if self._terminated:
                raise StateError("do_step called after terminate")
            if not (_TIME.contains(current_time) and _TIME.contains(current_time + step_size) and step_size > 0.0):
                raise InputError(f"the step [t, t + h] = [{current_time!r}, {current_time + step_size!r}] is not a "
                                 f"step forward inside {_TIME.text()} ({_TIME.why})")
            inputs = self._read_inputs()
            if self._params_dirty:
                try:
                    self._build_core(carry_state=True)
                except ParameterError as exc:
                    raise ParameterError(f"the parameters set since the last step are refused: {exc}") from None
                self._params_dirty = False
        except Exception as exc:  # nothing has changed: the host may fix the value and retry
            self._fail(where, exc)
            return False
        core, v, a, b = self._core, self._v, self._out_a, self._out_b
        cp = checkpoint(core)
        before = v[a:b]
        try:
            with np.errstate(all="ignore"):   # an overflow inside the core is no warning on stderr: the outputs are checked
                out = core.step(current_time, step_size, inputs)
            self._write_outputs(out)
            if not math.isfinite(sum(v[a:b])):   # nan/inf in an output (or a sum that overflows)
                self._check_outputs()
        except BaseException as exc:
            rollback(core, cp)
            v[a:b] = before
            if not isinstance(exc, Exception):  # KeyboardInterrupt, SystemExit: fmi2Fatal (balanced)
                raise
            self.log(f"{self._label()} {where}: {type(exc).__name__}: {exc}; the step is refused and the "
                     f"instance kept as it was before it", Fmi2Status.error)
            return False
        if self._fallen_vr is not None and v[self._fallen_vr] and not self._fallen_logged:
            self._fallen_logged = True
            reason = getattr(core, "fall_reason", None) or "the plant's fallen output is true"
            self.log(f"{self._label()}: the robot has fallen by t = {current_time + step_size!r}: "
                     f"{reason}", Fmi2Status.warning)
        return True

    # -- FMU state --------------------------------------------------------------------------------
    @binary_call
    def _get_fmu_state(self) -> Snapshot:
        """Every variable's value and the core's complete ``get_state()``, as a :class:`Snapshot`.

        Deep and alias-free (later steps of the core cannot change it), cheap enough to take before
        every step (event-synchronised master); JSON only when serialised.
        """
        try:
            core = (pickle.dumps(self._core.get_state(), pickle.HIGHEST_PROTOCOL)
                    if self._initialized else None)
            # _core_overrides is replaced, never mutated: a reference is a snapshot
            return Snapshot(type(self).__name__, self._names, tuple(self._v), self._initialized,
                             self._fallen_logged, self._core_overrides, core)
        except Exception as exc:
            self._fail("get_fmu_state", exc)
            raise

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        """The serialised state: a JSON document (format STATE_FORMAT), see :class:`Snapshot`.
        Never raises (called on the class: compat, bug 3); a failure serialises as invalid."""
        return compat.encode_state(state, lambda st: st.to_document() if isinstance(st, Snapshot) else st)

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        """The JSON document, or a compat.InvalidState that _set_fmu_state rejects (never raises)."""
        return compat.decode_state(state)

    @binary_call
    def _set_fmu_state(self, state):
        changed = False
        try:
            if isinstance(state, Snapshot):  # taken in this process
                if state.model != type(self).__name__ or state.names != self._names:
                    raise StateError(f"FMU state of {state.model!r} does not fit {type(self).__name__}")
                values, initialized, fallen_logged = state.values, state.initialized, state.fallen_logged
                core_state = None if state.core is None else pickle.loads(state.core)  # fresh copy
            else:  # a deserialised JSON document (undecodable bytes: rejected, KeyboardInterrupt re-raised)
                state = check_state_document(state, type(self).__name__)
                doc = state["values"]
                values = [x if n not in doc else c(doc[n]) for n, x, c in zip(self._names, self._v, self._casts)]
                initialized, fallen_logged = state["initialized"], state["fallen_logged"]
                core_state = (None if state["core"] is None
                              else pickle.loads(pickle.dumps(state["core"], pickle.HIGHEST_PROTOCOL)))
            if len(values) != len(self._v):
                raise StateError(f"FMU state has {len(values)} values, expected {len(self._v)}")
            changed = True
            self._v[:] = values  # in place: the variables' getters hold this list
            self._initialized = bool(initialized)
            self._fallen_logged = bool(fallen_logged)
            self._params_dirty = False
            self._failed = None
            self._in_init = self._in_init and not self._initialized
            overrides = state.core_overrides if isinstance(state, Snapshot) else state.get("core_overrides")
            if core_state is not None and overrides is None:
                self._core, self._core_overrides = self._table.core_for(self._v, self.factory.build, self._core,
                                                                        self._core_overrides)
                self._core.set_state(core_state)
            elif core_state is not None:
                # the core the state was taken from (its parameters), then its state; a tunable change
                # still pending then (a step refused it) is applied, and checked, at the next step again
                core = self._core if _same(overrides, self._core_overrides) else self.factory.build(dict(overrides))
                core.set_state(core_state)
                self._core, self._core_overrides = core, overrides
                self._params_dirty = not _same(self._table.changed(self._v), overrides)
        except Exception as exc:
            if changed:  # half set: refuse steps until a good state is set
                self._failed = f"set_fmu_state: {type(exc).__name__}: {exc}"
            self._fail("set_fmu_state", exc)
            raise
