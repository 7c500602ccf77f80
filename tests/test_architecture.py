"""The package's import structure (issue 16): no private name crosses a module boundary, no import cycle.

Read from the source with ``ast`` (nothing is imported), over every module of ``src/fobiped_fmu``:

* private names: ``from X import _name`` and ``X._name`` (X a package module bound by an import)
  where ``_name`` starts with ``_`` and is not a dunder, and X is another module of the package,
  fail; so does a module of the package importing its own package's private names from a
  different module. A *module* whose name starts with ``_`` (``blocks/fractional/_engines.py``,
  ``blocks/robots/_generated/``, ``_data/``) is private to its parent package: the modules of that
  package (and of its subpackages) may import it and its public names; no other module may.
* cycles: among the module-level imports (statements run at import time: the module body, class
  bodies, ``if``/``try`` blocks; not ``if TYPE_CHECKING:``), there is no cycle. Imports inside
  functions are not counted: they run after every module has loaded, and a few break what would
  be a cycle at load time (e.g. ``scenario`` -> ``systems`` inside a function). Importing
  ``a.b.c`` also runs the packages ``a.b`` (counted) and ``a`` (the package root
  ``fobiped_fmu``, whose ``__init__`` imports lazily, is not counted); a module's own parent
  packages are already loading when it runs and are not counted unless it names them
  (``from . import x`` counts as an import of the parent package).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "src" / "fobiped_fmu"
PKG = "fobiped_fmu"


def _modules() -> dict[str, Path]:
    mods = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = [PKG, *rel.parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _is_package(mod: str) -> bool:
    return MODULES[mod].name == "__init__.py"


def _resolve(mod: str, level: int, name: str | None) -> str:
    """The absolute module name of ``from <level dots><name> import ...`` written in ``mod``."""
    if level == 0:
        return name or ""
    base = mod.split(".") if _is_package(mod) else mod.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _owner_of_private_module(target: str) -> str | None:
    """The package a private module belongs to (the parent of its first private part), else None."""
    parts = target.split(".")
    for i, p in enumerate(parts):
        if _private(p):
            return ".".join(parts[:i])
    return None


def _runs_at_import(tree: ast.Module):
    """(node, at_import_time) for every import node; function bodies are not at import time."""
    out = []

    def visit(node, top):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, False)
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                visit(child, False)
            else:
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    out.append((child, top))
                visit(child, top)

    visit(tree, True)
    return out


def _is_type_checking(test) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
           (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _analyse():
    """(private-name uses, import edges at load time) of every package module; also fills ANY_IMPORTS."""
    private, edges = [], {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        aliases = {}   # local name -> package module it is bound to (import X / import X as Y / from P import mod)
        anywhere = ANY_IMPORTS.setdefault(mod, set())
        for node, top in _runs_at_import(tree):
            if isinstance(node, ast.Import):
                anywhere.update(a.name for a in node.names)
            elif node.level or node.module:
                anywhere.add(_resolve(mod, node.level, node.module))
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] != PKG:
                        continue
                    targets = [a.name]
                    aliases[a.asname or a.name] = a.name
                    _record(mod, targets, top, edges, private)
                continue
            base = _resolve(mod, node.level, node.module)
            if base.split(".")[0] != PKG or node.module == "__future__":
                continue
            targets = [base]
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in MODULES:              # from package import submodule
                    targets.append(sub)
                    aliases[a.asname or a.name] = sub
                    if _private(a.name):
                        _check_private_module(mod, sub, private)
                elif _private(a.name) and base != mod:
                    private.append((mod, base, a.name))
            _record(mod, targets, top, edges, private)
        for node in ast.walk(tree):            # X._name on a package module bound by an import
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and _private(node.attr):
                target = aliases.get(node.value.id)
                if target is not None and target != mod and f"{target}.{node.attr}" not in MODULES:
                    private.append((mod, target, node.attr))
    return private, edges


def _check_private_module(mod: str, target: str, private: list) -> None:
    owner = _owner_of_private_module(target)
    if owner is not None and not (mod == owner or mod.startswith(owner + ".")):
        private.append((mod, target, target.rsplit(".", 1)[1]))


def _record(mod: str, targets: list[str], top: bool, edges: dict, private: list) -> None:
    for target in targets:
        if target not in MODULES:
            continue
        _check_private_module(mod, target, private)
        if not top:
            continue
        # the target and the packages above it that are not the importer's own (already loading)
        parts = target.split(".")
        own = {".".join(mod.split(".")[:i]) for i in range(1, len(mod.split(".")) + 1)}
        for i in range(2, len(parts) + 1):
            dep = ".".join(parts[:i])
            if dep == mod or dep not in MODULES:
                continue
            if dep == target or dep not in own:
                edges[mod].add(dep)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), as sorted lists."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges[v]:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


ANY_IMPORTS: dict[str, set[str]] = {}   # module -> every module it imports, anywhere (functions included)
PRIVATE, EDGES = _analyse()

#: THE layer table (docs/architecture.md, "Layers"): a module may import its own layer and the
#: layers below it, never one above, anywhere in the module (imports inside functions too). The
#: package root (its lazy API: run, sweep, ...), __main__ and the one-release shims of old public
#: paths sit above everything and are not checked.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("errors", "resources", "algorithm", "files", "_data")),
    ("blocks", ("blocks",)),                 # the numpy cores and the catalogue
    ("design", ("design",)),                 # offline: sympy derivation, HZD tools
    ("scenario", ("scenario",)),
    ("results", ("results",)),
    ("fmi", ("fmi", "native")),              # the FMUs: pythonfmu wrappers, native builds
    ("cosim", ("cosim",)),                   # the master
    ("loop", ("loop",)),
    ("interop", ("interop",)),
    ("app", ("app",)),
)
UNCHECKED = {PKG, f"{PKG}.__main__", f"{PKG}.systems", f"{PKG}.fractional"}
#: third-party packages only some layers may import
FOREIGN = {"pythonfmu": "fmi", "pythonfmu3": "fmi", "fmpy": "fmi", "sympy": "design"}


def layer_of(mod: str) -> int | None:
    """Index in LAYERS of a package module (None: unchecked or outside the package)."""
    if mod in UNCHECKED or not mod.startswith(PKG + "."):
        return None
    head = mod.split(".")[1]
    for i, (_, heads) in enumerate(LAYERS):
        if head in heads:
            return i
    raise AssertionError(f"module {mod} is in no layer of LAYERS: add its folder to the table")


def layer_violations(imports: dict[str, set[str]]) -> list[str]:
    """``importer -> imported`` pairs that go up the layer table, or bring a foreign package into a
    layer below the one allowed to use it."""
    bad = []
    for mod, targets in imports.items():
        lm = layer_of(mod) if mod in MODULES else None   # (the detector test's hand-made modules: not ours)
        if lm is None:
            continue
        for target in targets:
            root = target.split(".")[0]
            if root in FOREIGN:
                allowed = [n for n, _ in LAYERS].index(FOREIGN[root])
                if lm < allowed and root != "sympy":
                    bad.append(f"{mod} ({LAYERS[lm][0]}) imports {target} (allowed from {FOREIGN[root]} up)")
                continue
            if root != PKG or target == PKG:
                continue
            lt = layer_of(target)
            if lt is not None and lt > lm:
                bad.append(f"{mod} ({LAYERS[lm][0]}) imports {target} ({LAYERS[lt][0]})")
    return sorted(bad)


def test_the_walk_sees_the_package():
    # the package's known layers are all found, and imports are seen (a walk that found nothing passes nothing)
    for mod in ("fobiped_fmu.blocks.core", "fobiped_fmu.blocks.toolkit", "fobiped_fmu.blocks.control.fopid", "fobiped_fmu.cosim.master",
                "fobiped_fmu.blocks.fractional._engines", "fobiped_fmu.blocks.robots._generated.rabbit"):
        assert mod in MODULES
    assert "fobiped_fmu.blocks.toolkit" in EDGES["fobiped_fmu.blocks.control.fopid"]
    assert "fobiped_fmu.blocks.core" in EDGES["fobiped_fmu.blocks.control.fopid"]
    assert "fobiped_fmu.blocks.fractional" in EDGES["fobiped_fmu.blocks.toolkit"]
    assert sum(len(v) for v in EDGES.values()) > 100


def test_detector_finds_private_imports_and_cycles(tmp_path):
    # the rules on a hand-made case: a private name, a private module from outside its package, a cycle
    src = {"fobiped_fmu.a": "from .b import _hidden\nfrom .p import _inner\n",
           "fobiped_fmu.b": "from . import a\n_hidden = 1\n"}
    saved = dict(MODULES)
    try:
        MODULES.clear()
        for name, text in src.items():
            p = tmp_path / (name.split(".")[-1] + ".py")
            p.write_text(text)
            MODULES[name] = p
        MODULES["fobiped_fmu"] = tmp_path / "__init__.py"
        (tmp_path / "__init__.py").write_text("")
        (tmp_path / "p").mkdir()
        (tmp_path / "p" / "__init__.py").write_text("")
        (tmp_path / "p" / "_inner.py").write_text("")
        MODULES["fobiped_fmu.p"] = tmp_path / "p" / "__init__.py"
        MODULES["fobiped_fmu.p._inner"] = tmp_path / "p" / "_inner.py"
        private, edges = _analyse()
    finally:
        MODULES.clear()
        MODULES.update(saved)
    assert ("fobiped_fmu.a", "fobiped_fmu.b", "_hidden") in private
    assert ("fobiped_fmu.a", "fobiped_fmu.p._inner", "_inner") in private
    assert _cycles(edges) == [["fobiped_fmu.a", "fobiped_fmu.b"]]


def test_no_private_name_crosses_a_module_boundary():
    found = sorted(set(PRIVATE))
    assert not found, "private names imported across modules (module, from, name):\n" + "\n".join(map(str, found))


def test_no_import_cycle():
    cycles = _cycles(EDGES)
    assert not cycles, "import cycles among the package's modules (module-level imports):\n" + \
        "\n".join(" <-> ".join(c) for c in cycles)


def test_every_module_is_in_a_layer():
    for mod in MODULES:
        layer_of(mod)


def test_no_import_goes_up_the_layer_table():
    bad = layer_violations(ANY_IMPORTS)
    assert not bad, "imports into a higher layer (docs/architecture.md, Layers):\n" + "\n".join(bad)
    assert "fobiped_fmu.blocks.core" in ANY_IMPORTS["fobiped_fmu.blocks.disturbance"]   # the walk sees imports


@pytest.mark.parametrize("importer,imported", [
    ("fobiped_fmu.scenario.file", "fobiped_fmu.cosim"),        # the scenario loading the whole master
    ("fobiped_fmu.interop.ssp", "fobiped_fmu.app.api"),        # SSP export through the API
    ("fobiped_fmu.loop.controller", "fobiped_fmu.app.api"),    # the controller export through the API
    ("fobiped_fmu.loop.reference", "fobiped_fmu.interop.ssp"), # the reference loop above the master's users
    ("fobiped_fmu.blocks.gait.rabbit", "fobiped_fmu.design.hzd"),  # a core reaching into the design tools
    ("fobiped_fmu.blocks.control.fopid", "pythonfmu"),         # a core importing FMI
])
def test_the_layer_check_can_fail(importer, imported):
    """Each upward edge the layer move removed (and a core importing FMI) is caught when reintroduced."""
    imports = {k: set(v) for k, v in ANY_IMPORTS.items()}
    imports[importer].add(imported)
    assert any(v.startswith(f"{importer} (") for v in layer_violations(imports))


def test_the_old_public_paths_still_import():
    """The README named fobiped_fmu.systems.system_from_scenario and fobiped_fmu.fractional.*; the
    one-release shims hand out the same objects as their new homes."""
    from fobiped_fmu import fractional, systems
    from fobiped_fmu.blocks import fractional as new_fractional
    from fobiped_fmu.loop import fmu_system

    assert systems.system_from_scenario is fmu_system.system_from_scenario
    assert fractional.CaputoDerivative is new_fractional.CaputoDerivative
    assert set(new_fractional.__all__) <= set(dir(fractional))
