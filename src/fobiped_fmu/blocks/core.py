"""Shared pieces of every block core: the port description, input/parameter checks, the range table
and cheap checkpoints.

    Range(lo, hi, lo_open, hi_open, why, inf)   the valid values of one parameter or input
    Port(..., range=Range)                      every Real input carries its range
    RANGES (class attribute of a params dataclass), ranges_of(cls), check_ranges(obj)
    GAIN, ORDER, ANGLE, VELOCITY, ...           the ranges shared by several cores (one per meaning)
    checkpoint(core) / rollback(core, cp)       an exact pre-step snapshot (the FMUs' rollback)

docs/ranges.md is generated from these tables (fobiped_fmu.blocks.ranges_doc).

A core is a plain class (no FMI) following the protocol of docs/architecture.md: a frozen parameter
dataclass, ``input_ports()``/``output_ports()`` returning :class:`Port` lists, ``feedthrough``,
``outputs``, ``reset()``, ``step(t, h, inputs)``, ``get_state()``/``set_state()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from fobiped_fmu.errors import InputError, ParameterError

KINDS = ("Real", "Integer", "Boolean")


def _num(x: float) -> str:
    """``x`` short (``1e+06``, ``0.01``) where that is exact, else in full (``2147483647``)."""
    short = f"{x:g}"
    return short if float(short) == x else repr(x)


@dataclass(frozen=True)
class Range:
    """The valid values of one parameter or input, from its meaning (one table read by the cores'
    checks, both FMU kinds, the scenario layer and docs/ranges.md).

    ``[lo, hi]`` with open ends where ``lo_open``/``hi_open``; an infinite bound means no bound on
    that side, but every value in a Range is finite (NaN, +-inf and non-numbers are never inside).
    why: the meaning, e.g. "a fractional order", "a time step (s)".
    """

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    why: str = ""
    inf: bool = False  # +inf is valid too (e.g. a window without an end)

    def contains(self, x) -> bool:
        """Whether ``x`` is a finite number inside the range (False for NaN, +-inf, non-numbers),
        or +inf where ``inf`` says so."""
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
            return False
        try:
            v = float(x)
        except OverflowError:  # an int beyond float range
            return False
        if not math.isfinite(v):
            return self.inf and v == math.inf
        if v < self.lo or (self.lo_open and v == self.lo):
            return False
        if v > self.hi or (self.hi_open and v == self.hi):
            return False
        return True

    def text(self) -> str:
        """``(0, 1]``, ``[1e-06, 0.01]``, ``|x| <= 1e+06``, ``x > 0``, ``x >= 0``, ``finite``
        (``... or inf`` where +inf is valid too)."""
        return self._text() + (" or inf" if self.inf else "")

    def _text(self) -> str:
        lo_inf, hi_inf = math.isinf(self.lo), math.isinf(self.hi)
        if lo_inf and hi_inf:
            return "finite"
        if lo_inf:
            return f"x {'<' if self.hi_open else '<='} {_num(self.hi)}"
        if hi_inf:
            return f"x {'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.lo == -self.hi and self.lo_open == self.hi_open:
            return f"|x| {'<' if self.hi_open else '<='} {_num(self.hi)}"
        return f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{')' if self.hi_open else ']'}"

    def check(self, name: str, x, error=ParameterError) -> float:
        """``float(x)`` if inside, else raise ``error("{name} = {x!r} is outside {text} ({why})")``."""
        if not self.contains(x):
            why = f" ({self.why})" if self.why else ""
            raise error(f"{name} = {x!r} is outside {self.text()}{why}")
        return float(x)


#: the largest gain element any core accepts (a gain matrix's elements, a scalar gain): far above
#: every shipped gain (<= 50), low enough that gain times any admitted error stays finite
MAX_GAIN = 1e6

#: ranges shared by the cores' Port tables and parameter dataclasses (one entry per meaning);
#: the bounds of signals lie far outside any walk and only keep every product finite
GAIN = Range(-MAX_GAIN, MAX_GAIN, why="a gain element (the gain matrix must be positive definite)")
ORDER = Range(0.01, 1.0, why="a fractional order; 1 = integer order")
OPEN_UNIT = Range(0.0, 1.0, lo_open=True, hi_open=True, why="an exponent in (0, 1)")
ANGLE = Range(-1e3, 1e3, why="an angle (rad)")
VELOCITY = Range(-1e4, 1e4, why="an angular velocity (rad/s)")
MOMENTUM = Range(-1e6, 1e6, why="a generalised momentum (kg.m2/s)")
TORQUE = Range(-1e6, 1e6, why="a torque (N.m)")
SLIDING = Range(-1e6, 1e6, why="a sliding variable")
SIGNAL = Range(-1e6, 1e6, why="a signal (a torque, N.m)")
TIME = Range(-1e9, 1e9, why="a time (s)")
COUNT = Range(0, 2 ** 31 - 1, why="a count (impacts)")
STAMP = Range(-1, 2 ** 31 - 1, why="a segment stamp (-1: not connected)")
CHANNELS = Range(1, 50, why="a number of channels")
CHANNEL_INDEX = Range(0, 49, why="a 0-based channel index")


def ranges_of(cls_or_obj: Any) -> dict[str, Range]:
    """``{field: Range}`` of a parameter dataclass (class or instance): its ``RANGES`` class
    attribute, merged along the class's bases (a subclass's entry wins)."""
    cls = cls_or_obj if isinstance(cls_or_obj, type) else type(cls_or_obj)
    out: dict[str, Range] = {}
    for c in reversed(cls.__mro__):
        out.update(c.__dict__.get("RANGES", {}) or {})
    return out


def check_ranges(obj: Any, error=ParameterError) -> None:
    """Check every field of ``obj`` named in its ``RANGES`` (a vector/matrix field: every element;
    None and strings are skipped), raising ``error`` naming the field (element) and value."""
    for name, rng in ranges_of(obj).items():
        value = getattr(obj, name, None)
        if value is None or isinstance(value, str):
            continue
        if isinstance(value, (int, float, np.integer, np.floating, bool, np.bool_)):
            rng.check(name, value, error)
            continue
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise error(f"{name} = {value!r} is not a number or an array of numbers") from None
        if arr.ndim == 0:
            rng.check(name, float(arr), error)
            continue
        flat = arr.ravel().tolist()
        if all(rng.contains(v) for v in flat):
            continue
        for idx in np.ndindex(arr.shape):
            v = float(arr[idx])
            if not rng.contains(v):
                label = ",".join(str(i + 1) for i in idx)
                rng.check(f"{name}[{label}]", v, error)


@dataclass(frozen=True)
class Port:
    """One input or output of a block.

    name: base name; vectors appear in FMI as ``name[1]`` ... ``name[size]``.
    size: 0 for a scalar, k >= 1 for a vector of k elements.
    kind: "Real", "Integer" or "Boolean".
    unit: SI unit string ("rad", "N.m", ...), "" for dimensionless.
    description: one line, shown in the FMU's model description.
    start: start value (scalar, used for every element of a vector).
    range: the valid values (:class:`Range`) of an input, from its meaning; None = any finite value.
    """

    name: str
    size: int = 0
    kind: str = "Real"
    unit: str = ""
    description: str = ""
    start: float = 0.0
    range: Range | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ParameterError(f"Port {self.name!r}: kind = {self.kind!r} is not one of {KINDS}")
        if self.size < 0:
            raise ParameterError(f"Port {self.name!r}: size = {self.size} is negative")

    def element_names(self) -> list[str]:
        """FMI structured names of the port's scalars (``q[1]``, ``q[2]`` or just ``H``)."""
        if self.size == 0:
            return [self.name]
        return [f"{self.name}[{i}]" for i in range(1, self.size + 1)]


def params_from(cls: type, params: Any, overrides: dict) -> Any:
    """A core's parameter object from its ``(params=None, **overrides)`` arguments: ``cls(**overrides)``
    without ``params``, else ``params`` itself or, with overrides, a new ``cls`` holding its fields
    and the overrides (validated again by ``cls``)."""
    if params is None:
        return cls(**overrides)
    if overrides:
        return cls(**{**{f.name: getattr(params, f.name) for f in fields(params)}, **overrides})
    return params


_F64 = np.dtype(np.float64)
_ndarray = np.ndarray
_isfinite = math.isfinite


def check_vector(name: str, value: Any, size: int) -> np.ndarray:
    """Return ``value`` as a float array of shape (size,), or raise InputError naming it."""
    # fast path: already a float64 vector of the right shape, finite iff the sum of its values is
    # (values whose sum overflows take the full check below)
    if type(value) is _ndarray and value.dtype is _F64 and value.shape == (size,) and _isfinite(sum(value.tolist())):
        return value
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.shape != (size,):
        raise InputError(f"{name}: expected {size} values, got shape {arr.shape} ({value!r})")
    with np.errstate(over="ignore", invalid="ignore"):
        finite = _isfinite(arr.dot(arr)) or bool(np.all(np.isfinite(arr)))
    if not finite:
        bad = [f"{name}[{i + 1}] = {v}" for i, v in enumerate(arr) if not math.isfinite(v)]
        raise InputError(f"non-finite input: {', '.join(bad)}")
    return arr


def check_step(t: float, h: float) -> None:
    """Validate a communication step's time and size, raising InputError naming the bad one."""
    if type(t) is float and type(h) is float and _isfinite(t) and _isfinite(h) and h > 0.0:
        return
    if not (isinstance(t, (int, float, np.floating)) and math.isfinite(t)):
        raise InputError(f"t = {t!r} is not a finite number")
    if not (isinstance(h, (int, float, np.floating)) and math.isfinite(h) and h > 0):
        raise InputError(f"h = {h!r} must be a finite number > 0")


def require_open_unit(name: str, value: float) -> float:
    """Check 0 < value < 1 (orders and exponents), raising ParameterError otherwise."""
    v = float(value)
    if not (math.isfinite(v) and 0.0 < v < 1.0):
        raise ParameterError(f"{name} = {value!r} is outside (0, 1)")
    return v


def require_positive(name: str, value: float) -> float:
    """Check value > 0, raising ParameterError otherwise."""
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ParameterError(f"{name} = {value!r} must be > 0")
    return v


def gain_matrix(name: str, value: Any, size: int) -> np.ndarray:
    """A gain given as a scalar (times identity), a vector (diagonal) or a (size, size) matrix.

    Returns the (size, size) matrix; raises ParameterError unless it is symmetric positive definite.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        mat = float(arr) * np.eye(size)
    elif arr.shape == (size,):
        mat = np.diag(arr)
    elif arr.shape == (size, size):
        mat = arr.copy()
    else:
        raise ParameterError(f"{name}: expected a scalar, {size} values or a {size}x{size} matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(mat)):
        raise ParameterError(f"{name} = {value!r} is not finite")
    if not np.allclose(mat, mat.T):
        raise ParameterError(f"{name} = {value!r} is not symmetric")
    if np.linalg.eigvalsh(mat).min() <= 0.0:
        raise ParameterError(f"{name} = {value!r} is not positive definite")
    return mat


def to_jsonable(obj: Any) -> Any:
    """Convert numpy arrays/scalars inside nested dicts/lists to plain Python numbers and lists."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    return obj


def evaluate(core, t: float, h: float, inputs: dict) -> dict:
    """The outputs ``core.step(t, h, inputs)`` would give, without committing anything: the core's
    state is saved and restored (bit-exact by the Core protocol). Used for consistent initial
    outputs of sampled blocks (docs/architecture.md, "Initialisation")."""
    state = core.get_state()
    try:
        return dict(core.step(t, h, inputs))
    finally:
        core.set_state(state)


# ------------------------------------------------------------------ checkpoints (cheap rollback)
_ATOMIC = frozenset((float, int, bool, str, bytes, type(None), np.float64, np.int64, np.bool_, complex))
_ARR, _LIST, _DICT, _TUPLE, _OBJ, _REF, _OWN = range(7)


_TYPE_KIND: dict[type, int] = {}   # per class: how a checkpoint treats its instances (_OWN, _OBJ, _REF)
_TYPE_CONFIG: dict[type, frozenset] = {}   # per class: its ``_CONFIG`` attribute names (not walked)


def _kind_of(t: type) -> int:
    """_OWN: an engine whose ``_snapshot`` covers all it changes (``_SNAPSHOT_COMPLETE``); _OBJ:
    objects whose attributes a checkpoint walks: cores, fractional operators and engines (they
    have ``get_state``) and what declares ``_CHECKPOINT = True`` (toolkit.ImpactBoundary); _REF:
    anything else (configuration: models, parameters, functions), kept by reference. A walked
    class may name in ``_CONFIG`` the attributes it sets at construction only (never reassigned or
    mutated): a checkpoint skips them (tests/blocks/test_checkpoint.py checks the result)."""
    kind = _TYPE_KIND.get(t)
    if kind is None:
        if getattr(t, "_SNAPSHOT_COMPLETE", False):
            kind = _OWN
        elif issubclass(t, type) or not hasattr(t, "__dict__"):
            kind = _REF
        elif getattr(t, "_CHECKPOINT", False) or callable(getattr(t, "get_state", None)):
            kind = _OBJ
        else:
            kind = _REF
        _TYPE_KIND[t] = kind
        _TYPE_CONFIG[t] = frozenset(getattr(t, "_CONFIG", ()))
    return kind


def _snap(v, memo: dict):
    t = type(v)
    if t in _ATOMIC:
        return v
    key = id(v)
    if key in memo:
        return memo[key]
    if t is np.ndarray:
        s = (_ARR, v, v.copy() if v.flags.writeable else None)
    elif t is list:
        s = (_LIST, v, [x if type(x) in _ATOMIC else _snap(x, memo) for x in v])
    elif t is dict:
        s = (_DICT, v, {k: x if type(x) in _ATOMIC else _snap(x, memo) for k, x in v.items()})
    elif t is tuple:
        s = (_TUPLE, v, tuple(_snap(x, memo) for x in v if type(x) not in _ATOMIC))
    else:
        kind = _kind_of(t)
        if kind == _OWN:
            s = (_OWN, v, v._snapshot())
        elif kind == _OBJ:
            saved: dict = {}
            memo[key] = s = (_OBJ, v, saved)   # entered first: an object reachable twice is walked once
            config = _TYPE_CONFIG[t]
            for k, x in vars(v).items():
                saved[k] = x if type(x) in _ATOMIC or k in config else _snap(x, memo)
            return s
        else:
            s = (_REF, v, None)
    memo[key] = s
    return s


def _back(s, done: set):
    if type(s) is not tuple or len(s) != 3 or type(s[0]) is not int:
        return s   # an atomic value
    kind, obj, saved = s
    if id(obj) in done or kind == _REF:
        return obj
    done.add(id(obj))
    if kind == _ARR:
        if saved is not None:
            obj[...] = saved
    elif kind == _LIST:
        obj[:] = [_back(x, done) for x in saved]
    elif kind == _DICT:
        obj.clear()
        obj.update((k, _back(x, done)) for k, x in saved.items())
    elif kind == _TUPLE:
        for x in saved:
            _back(x, done)
    elif kind == _OWN:
        obj._restore(saved)
    else:
        d = vars(obj)
        for k in [k for k in d if k not in saved]:
            del d[k]
        for k, x in saved.items():
            d[k] = _back(x, done)
    return obj


def checkpoint(core) -> Any:
    """A snapshot of ``core`` that :func:`rollback` restores exactly, much cheaper than
    ``get_state()`` (no JSON conversion): the core's attributes, walked into its operators and
    containers, arrays copied, configuration (models, parameters) kept by reference; an object
    with ``_SNAPSHOT_COMPLETE`` (the SOE and exact fractional engines) by its own ``_snapshot()``.
    Objects keep their identity (arrays are written back in place, so views stay valid). A core
    that is not a
    block of this package (no attributes to walk) is snapshotted by ``get_state``.
    Measured per step (docs/architecture.md "Statuses"); tests/blocks/test_checkpoint.py checks
    that a rollback after steps across impacts gives back the same ``get_state()``."""
    if _kind_of(type(core)) != _OBJ:
        return ("state", core.get_state())
    return _snap(core, {})


def rollback(core, cp) -> None:
    """Restore ``core`` to the :func:`checkpoint` ``cp`` taken from it."""
    if type(cp) is tuple and cp and cp[0] == "state":
        core.set_state(cp[1])
        return
    _back(cp, set())
