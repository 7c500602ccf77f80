"""The FMU state of the wrappers: the versioned JSON document both write, and the co-simulation
wrapper's in-memory snapshot (no pythonfmu).

    STATE_FORMAT                              version of the serialised state document
    state_document(model, values, ...)        the document of either wrapper (fmi.base, fmi3.model)
    check_state_document(state, model)        the document, or StateError naming why not
    Snapshot                                  fmi.base's in-memory state (JSON only when serialised)
"""

from __future__ import annotations

import pickle

from fobiped_fmu.blocks.core import to_jsonable
from fobiped_fmu.errors import StateError
from fobiped_fmu.fmi.compat import rejected_state

#: version of the serialised FMU state document (both wrappers: state_document)
STATE_FORMAT = 1


def state_document(model: str, values: dict, initialized: bool, fallen_logged: bool, core_overrides: dict,
                   core, **extra) -> dict:
    """The FMU state of either wrapper as a JSON document (format :data:`STATE_FORMAT`).

    ``values``: every variable's value by name; ``core``: the core's ``get_state()`` made JSON-like
    (None before initialisation); ``extra``: the wrapper's own entries (Model Exchange: ``time``,
    the continuous state ``x``), placed after ``values``.
    """
    return {"format": STATE_FORMAT, "model": model, "values": values, **extra, "initialized": initialized,
            "fallen_logged": fallen_logged, "core_overrides": to_jsonable(core_overrides), "core": core}


def check_state_document(state, model: str) -> dict:
    """``state`` if it is a deserialised state document of ``model`` (:func:`state_document`),
    else StateError naming why: a compat.InvalidState or a document marked invalid (its reason;
    KeyboardInterrupt re-raised, compat.rejected_state), not a dict, another model or format."""
    reason = rejected_state(state)
    if reason is not None:
        raise StateError(reason)
    if not isinstance(state, dict):
        raise StateError(f"FMU state is a {type(state).__name__}, not a state of {model}")
    if state.get("format") != STATE_FORMAT or state.get("model") != model:
        raise StateError(f"FMU state of {state.get('model')!r} (format {state.get('format')!r}) "
                         f"does not fit {model}")
    return state


class Snapshot:
    """An FMU state in memory (what ``_get_fmu_state`` hands the binary): cheap to take.

    ``values`` is a tuple copy of the flat value list (immutable scalars), ``core`` the core's
    ``get_state()`` pickled (a deep, alias-free copy of plain data: pickle keeps floats bit-exact),
    ``names`` the instance's shared tuple of variable names. ``fmi.base.CoreSlave._fmu_state_to_bytes``
    turns it into the JSON document (:func:`state_document`, format STATE_FORMAT) only when the
    host serialises it.
    """

    __slots__ = ("model", "names", "values", "initialized", "fallen_logged", "core_overrides", "core")

    def __init__(self, model, names, values, initialized, fallen_logged, core_overrides, core):
        self.model = model
        self.names = names
        self.values = values
        self.initialized = initialized
        self.fallen_logged = fallen_logged
        self.core_overrides = core_overrides
        self.core = core

    def to_document(self) -> dict:
        """The serialised form: plain JSON types only."""
        return state_document(self.model, dict(zip(self.names, self.values)), self.initialized,
                              self.fallen_logged, self.core_overrides,
                              None if self.core is None else to_jsonable(pickle.loads(self.core)))


__all__ = ["STATE_FORMAT", "state_document", "check_state_document", "Snapshot"]
