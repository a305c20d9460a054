"""The shape of the code: layers that import only downwards, no import circle, pure cores, a thin CLI,
recipes that only wire records, ``@units`` on every dataset, every package shipped.

Imports are read from the syntax of every module and resolved to labflow modules: ``import a.b``,
``from a import b`` (``b`` a module or a name in ``a``), relative imports, ``importlib.import_module``
and ``__import__`` of a constant name (with ``package=`` for a relative one), and reaches into
``sys.modules[...]`` / ``sys.modules.get(...)``. Imports inside functions and under ``TYPE_CHECKING``
count too: a circle there is a type in the wrong module all the same. Each rule has a self-test that
plants a violation and checks the rule finds it.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

from labflow.compat import tomllib

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "labflow"

# ------------------------------------------------------------------------------------- modules


def module_name(path: Path, root: Path = ROOT) -> str:
    """``labflow/a/b.py`` -> ``labflow.a.b``; a package's ``__init__.py`` is the package."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def all_modules(pkg: Path = PKG, root: Path = ROOT) -> dict[str, Path]:
    """Every module of the package, by dotted name."""
    return {module_name(p, root): p for p in sorted(pkg.rglob("*.py"))}


@dataclass(frozen=True)
class Import:
    line: int
    name: str  # the dotted name imported, resolved (absolute)


def _constant(node: ast.AST | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _absolute(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - level + 1]
    return ".".join(base + ([name] if name else []))


def imports_of(path: Path, module: str, known: set[str]) -> list[Import]:
    """Every import in ``path`` (the module ``module``), resolved; ``known``: the package's modules."""
    is_package = path.name == "__init__.py"
    found: list[Import] = []
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(module, is_package, node.level, node.module) if node.level else node.module or ""
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        elif isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            target = _constant(node.args[0]) if node.args else None
            if called in ("import_module", "__import__") and target:
                package = next((_constant(k.value) for k in node.keywords if k.arg == "package"), None)
                if target.startswith(".") and package:
                    level = len(target) - len(target.lstrip("."))
                    target = _absolute(package, True, level, target.lstrip(".") or None)
                names = [target]
            elif called == "get" and isinstance(func, ast.Attribute) and target \
                    and _dotted(func.value) == "sys.modules":
                names = [target]
        elif isinstance(node, ast.Subscript) and _dotted(node.value) == "sys.modules":
            target = _constant(node.slice)
            names = [target] if target else []
        found += [Import(getattr(node, "lineno", 0), n) for n in names if n]
    return found


def _owner(name: str, known: set[str]) -> str | None:
    """The labflow module ``name`` lies in (the longest known prefix), None outside labflow."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(modules: dict[str, Path]) -> dict[str, dict[str, int]]:
    """module -> {labflow module it imports: first line}."""
    known = set(modules)
    graph: dict[str, dict[str, int]] = {}
    for module, path in modules.items():
        edges: dict[str, int] = {}
        for imp in imports_of(path, module, known):
            owner = _owner(imp.name, known)
            if owner and owner != module:
                edges.setdefault(owner, imp.line)
        graph[module] = edges
    return graph


def circles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The import circles: strongly connected sets of more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:  # recursive: labflow's imports are a few dozen deep at most
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


# --------------------------------------------------------------------------------------- layers

LAYERS: dict[str, set[str]] = {
    # what every layer may use: errors, units, checks, choices, small process helpers
    "base": {"labflow", "errors", "units", "validate", "choices", "compat", "machine", "memory", "robust",
             "child_process", "outputs", "interrupt", "threads"},
    "io": {"io"},  # readers and writers of outside formats
    "core": {"optics", "litho", "afm", "capture", "design", "handoff", "synthetic",
             "distributed"},  # pure maths
    "store": {"store"},  # records on disk
    "records": {"records"},  # the typed record kinds, over the store and the cores
    "report": {"report"},  # pages and plots of numbers
    "recipes": {"recipes"},  # store records in -> core -> store records out
    "server": {"server"},  # the store's one writer across machines
    "demo": {"demo"},  # the whole loop on synthesised data
    "cli": {"cli"},  # the thin command layer
    "entry": {"console", "__main__"},  # the console script, python -m labflow
}
"""Each top-level package or module of labflow, by layer (``labflow`` itself: its ``__init__``)."""
MAY_IMPORT: dict[str, set[str]] = {
    "base": {"base"},
    "io": {"base", "io"},
    "core": {"base", "io", "core"},
    "store": {"base", "io", "store"},
    "records": {"base", "io", "core", "store", "records"},
    "report": {"base", "io", "core", "records", "report"},
    "recipes": {"base", "io", "core", "store", "records", "report", "recipes"},
    "server": {"base", "io", "store", "records", "server"},
    "demo": {"base", "io", "core", "store", "records", "report", "recipes", "demo"},
    "cli": {"base", "io", "core", "store", "records", "report", "recipes", "server", "demo", "cli"},
    "entry": {"base", "cli", "entry"},
}
"""The layers a layer may import: itself and those below it, never one above (no upward arrow);
the cores and the store are siblings and never import each other."""


def layer_of(module: str) -> str | None:
    top = module.split(".")[1] if "." in module else "labflow"
    return next((layer for layer, tops in LAYERS.items() if top in tops), None)


def layer_findings(graph: dict[str, dict[str, int]]) -> list[str]:
    """Imports that go up (or sideways into a sibling layer), and modules in no layer."""
    found = []
    for module, edges in sorted(graph.items()):
        layer = layer_of(module)
        if layer is None:
            found.append(f"{module} is in no layer: add its package to LAYERS")
            continue
        for target, line in sorted(edges.items()):
            other = layer_of(target)
            if other is not None and other not in MAY_IMPORT[layer]:
                found.append(f"{module}:{line} ({layer}) imports {target} ({other})")
    return found


def test_no_import_circle():
    assert circles(import_graph(all_modules())) == []


def test_every_module_is_in_a_layer_and_imports_only_downwards():
    assert set(LAYERS) == set(MAY_IMPORT)
    assert layer_findings(import_graph(all_modules())) == []


def test_the_import_rules_find_what_they_state(tmp_path):
    """Each way of importing is resolved, a circle through any of them is found, so is an upward arrow."""
    pkg = tmp_path / "labflow"
    files = {
        "__init__.py": "",
        "errors.py": "",
        "store/__init__.py": "from labflow import design\n",  # `from labflow import x`: an upward... sideways
        "store/a.py": "from . import b\n",  # relative
        "store/b.py": "import importlib\nm = importlib.import_module('labflow.store.c')\n",
        "store/c.py": "import sys\ndef f():\n    return sys.modules.get('labflow.store.a')\n",
        "design/__init__.py": "from ..errors import *\n",
        "design/x.py": "def g():\n    from labflow.store.a import thing\n",  # lazy import: still an arrow
        "cli/__init__.py": "import sys\nsys.modules['labflow.console']\n",
        "console.py": "from labflow.cli import app\n",
        "nowhere/__init__.py": "",
    }
    for name, text in files.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    graph = import_graph(all_modules(pkg, tmp_path))
    assert graph["labflow.store"] == {"labflow.design": 1}
    assert graph["labflow.design"] == {"labflow.errors": 1}
    assert circles(graph) == [["labflow.cli", "labflow.console"],
                              ["labflow.store.a", "labflow.store.b", "labflow.store.c"]]
    assert layer_findings(graph) == [
        "labflow.cli:2 (cli) imports labflow.console (entry)",
        "labflow.design.x:2 (core) imports labflow.store.a (store)",
        "labflow.nowhere is in no layer: add its package to LAYERS",
        "labflow.store:1 (store) imports labflow.design (core)"]


# ------------------------------------------------------------------------------ cores and the CLI

CORES = sorted(LAYERS["core"])


def _external(path: Path) -> set[str]:
    """Top-level names of everything ``path`` imports (labflow's own included)."""
    return {imp.name.split(".")[0] for imp in imports_of(path, module_name(path), set(all_modules()))}


def test_core_modules_never_import_the_store_or_the_cli():
    outer = re.compile(r"labflow\.(store|cli|recipes)\b")
    graph = import_graph(all_modules())
    offenders = {m: sorted(t for t in edges if outer.match(t)) for m, edges in graph.items()
                 if layer_of(m) == "core"}
    assert not {m: found for m, found in offenders.items() if found}


def test_cli_does_no_maths():
    for path in (PKG / "cli").glob("*.py"):
        assert not {"numpy", "torch", "scipy", "cv2"} & _external(path), path


def test_every_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.rglob("__init__.py")}
    assert found <= listed, f"add to pyproject [tool.setuptools] packages: {sorted(found - listed)}"


# -------------------------------------------------------------------------------------- @units

SCOPES = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Module)
UNIT_WRITERS = {"create_dataset", "require_dataset"}
"""h5py's dataset makers: the dataset must get a ``units`` attribute."""


def _sets_units(node: ast.AST, name: str) -> bool:
    """Whether ``node`` sets the ``units`` attribute of the dataset bound to ``name``."""
    for n in ast.walk(node):
        if isinstance(n, ast.Subscript) and isinstance(n.ctx, ast.Store) \
                and _dotted(n.value) == f"{name}.attrs" and _constant(n.slice) == "units":
            return True
        if isinstance(n, ast.Call) and _dotted(n.func) in (f"{name}.attrs.create", f"{name}.attrs.modify") \
                and n.args and _constant(n.args[0]) == "units":
            return True
        if isinstance(n, ast.Call) and _dotted(n.func) == f"{name}.attrs.update" and (
                any(k.arg == "units" for k in n.keywords)
                or any(isinstance(a, ast.Dict) and "units" in map(_constant, a.keys) for a in n.args)):
            return True
    return False


def _parents(tree: ast.AST) -> dict[ast.AST, ast.AST]:
    return {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}


def _units_argument(call: ast.Call, position: int) -> ast.AST | None:
    keyword = next((k.value for k in call.keywords if k.arg == "units"), None)
    return keyword if keyword is not None else (call.args[position] if len(call.args) > position else None)


def units_findings(path: Path) -> list[str]:
    """Datasets made without ``@units``: an h5py ``create_dataset``/``require_dataset`` whose result gets
    no ``units`` attribute (keyword ``units=``, an ``attrs={"units": ...}`` dict, ``ds.attrs["units"] =``
    later in the same function, ``ds.attrs.create/modify("units", ...)``, ``ds.attrs.update(units=...)``
    or ``....create_dataset(...).attrs["units"] =`` on the call itself); and a store ``create_array``
    (``RecordWriter.create_array(name, shape, dtype, units)``, ``h5layout.create_array(entry, name,
    shape, dtype, units)``) given no units or empty ones."""
    tree = ast.parse(path.read_text())
    parent = _parents(tree)
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        where = f"{path.name}:{node.lineno}"
        if node.func.attr == "create_array":
            units = _units_argument(node, 4 if _dotted(node.func.value).endswith("h5layout") else 3)
            if units is None or (isinstance(units, ast.Constant) and not units.value):
                found.append(f"{where} create_array without units")
            continue
        if node.func.attr not in UNIT_WRITERS:
            continue
        attrs = next((k.value for k in node.keywords if k.arg == "attrs"), None)
        if any(k.arg == "units" for k in node.keywords) or (
                isinstance(attrs, ast.Dict) and "units" in map(_constant, attrs.keys)):
            continue
        up = parent.get(node)
        if isinstance(up, ast.Attribute) and up.attr == "attrs":
            sub = parent.get(up)
            if isinstance(sub, ast.Subscript) and isinstance(sub.ctx, ast.Store) \
                    and _constant(sub.slice) == "units":
                continue
        bound = None
        if isinstance(up, (ast.Assign, ast.AnnAssign, ast.NamedExpr)):
            targets = up.targets if isinstance(up, ast.Assign) else [up.target]
            bound = next((t.id for t in targets if isinstance(t, ast.Name)), None)
        scope = up
        while scope is not None and not isinstance(scope, SCOPES):
            scope = parent.get(scope)
        if bound is None or scope is None or not _sets_units(scope, bound):
            found.append(f"{where} {node.func.attr} without @units")
    return sorted(found, key=lambda f: int(f.split(":")[1].split()[0]))


def test_every_dataset_writer_sets_units():
    found = [f for path in PKG.rglob("*.py") for f in units_findings(path)]
    assert found == []


def test_the_units_rule_finds_what_it_states(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(
        "def f(g, w, h5layout, a):\n"
        "    ds = g.create_dataset('a', data=a)\n"  # 2: given units on line 14
        "    g.create_dataset('b', data=a)\n"  # 3: not bound
        "    yield g.create_dataset('c', data=a)\n"  # 4: handed on
        "    ok1 = g.create_dataset('d', data=a)\n    ok1.attrs['units'] = 'm'\n"
        "    g.create_dataset('e', data=a).attrs['units'] = 'm'\n"
        "    ok2 = g.require_dataset('f', (2,), 'f4')\n    ok2.attrs.create('units', 'm')\n"
        "    ok3 = g.create_dataset('g', data=a)\n    ok3.attrs.update({'units': 'rad'})\n"
        "    g.create_dataset('h', data=a, attrs={'units': 'm'})\n"
        "    other = g.create_dataset('i', data=a)\n"  # 13: the units below are another's
        "    ds.attrs['units'] = 'm'\n"
        "    w.create_array('a', (2,), 'f4', '')\n"  # 15: empty units
        "    w.create_array('a', (2,), 'f4')\n"  # 16: none
        "    h5layout.create_array(g, 'a', (2,), 'f4', units='m')\n"
        "    w.create_array('a', (2,), 'f4', 'm', pitch=(1e-6, 1e-6))\n"
        "def later(g, a):\n    x = g.create_dataset('j', data=a)\n    return x\n"  # 20: no units in scope
    )
    assert units_findings(bad) == [
        "bad.py:3 create_dataset without @units", "bad.py:4 create_dataset without @units",
        "bad.py:13 create_dataset without @units", "bad.py:15 create_array without units",
        "bad.py:16 create_array without units", "bad.py:20 create_dataset without @units"]


# ------------------------------------------------------------------------------ thin recipes

RECIPES = PKG / "recipes"
RECIPE = "labflow.recipes"
RUNTIME = "labflow.recipes._runtime"
NUMERICAL_IMPORTS = ("cv2", "scipy", "matplotlib", "PIL", "skimage", "tifffile", "torch.nn", "torch.fft",
                     "numpy.fft", "numpy.linalg")
PLUMBING_CALLS = {
    "np": {"asarray", "ascontiguousarray", "array", "stack", "concatenate", "zeros", "ones", "full", "empty",
           "frombuffer", "arange", "isfinite"},
    "torch": {"as_tensor", "tensor", "from_numpy", "device", "no_grad", "cuda.is_available"},
    "math": {"isfinite", "isnan", "isclose", "ceil"},
}
MATHS_METHODS = {"mean", "sum", "std", "var", "median", "cumsum", "cumprod", "prod", "dot", "matmul", "round",
                 "clip", "clamp", "reshape", "diff", "abs", "square", "sqrt", "exp", "log", "angle", "conj",
                 "norm", "percentile", "quantile", "argsort", "sort", "bincount", "fft", "interp"}
ARITHMETIC = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow, ast.MatMult)


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return node.id if isinstance(node, ast.Name) else ""


def _literal(node: ast.AST) -> bool:
    """A literal: a constant, an f-string, a negated literal, or a list/tuple/set display of literals."""
    if isinstance(node, (ast.Constant, ast.JoinedStr)):
        return True
    if isinstance(node, ast.UnaryOp):
        return _literal(node.operand)
    return isinstance(node, (ast.List, ast.Tuple, ast.Set)) and all(_literal(e) for e in node.elts)


def recipe_findings(path: Path, known: set[str] | None = None) -> list[str]:
    """Where a recipe module does more than wire records (see :func:`test_recipes_only_wire_records`)."""
    known = known if known is not None else set(all_modules())
    tree = ast.parse(path.read_text())
    found: list[str] = []
    for imp in imports_of(path, f"labflow.recipes.{path.stem}", known):
        where = f"{path.name}:{imp.line}"
        if imp.name.startswith(NUMERICAL_IMPORTS):
            found.append(f"{where} imports {imp.name}")
        owner = _owner(imp.name, known) or imp.name
        if re.fullmatch(r"labflow\.recipes\.\w+", owner) and owner not in (RUNTIME, f"{RECIPE}.{path.stem}"):
            found.append(f"{where} imports the recipe module {owner}")
    for node in ast.walk(tree):
        where = f"{path.name}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Call):
            name = _dotted(node.func)
            head, _, rest = name.partition(".")
            head = {"numpy": "np"}.get(head, head)
            if head in PLUMBING_CALLS and rest and rest not in PLUMBING_CALLS[head] and not rest[0].isupper():
                found.append(f"{where} calls {name}")
            elif isinstance(node.func, ast.Attribute) and node.func.attr in MATHS_METHODS:
                found.append(f"{where} calls .{node.func.attr}()")
            elif name == "range" and any(isinstance(p, (ast.For, ast.comprehension)) for p in ast.walk(tree)
                                         if getattr(p, "iter", None) is node):
                found.append(f"{where} loops over an index range")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
            found.append(f"{where} multiplies matrices")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ARITHMETIC) \
                and not (_literal(node.left) or _literal(node.right)):
            found.append(f"{where} computes {ast.unparse(node)}")
        elif isinstance(node, ast.AugAssign) and isinstance(node.op, ARITHMETIC) and not _literal(node.value):
            found.append(f"{where} computes {ast.unparse(node)}")
    return sorted(found, key=lambda f: int(f.split(":")[1].split()[0]))


def _arithmetic(findings: list[str]) -> list[str]:
    return [f for f in findings if " computes " in f]


def test_recipes_only_wire_records():
    """A recipe reads records, calls the library and stores records; the maths and the drawing live in
    the library, where they are tested on their own. Checked on the syntax of every recipe module:

    - it imports no other recipe module (only ``labflow.recipes._runtime``), however the import is
      written (``from labflow.recipes import x``, relative, ``importlib``);
    - it imports no numerical or drawing library (cv2, scipy, matplotlib, PIL, skimage, tifffile,
      torch.nn, torch.fft, numpy.fft, numpy.linalg);
    - its numpy, torch and math calls are array plumbing only: making, stacking and converting arrays
      (``PLUMBING_CALLS``), not computing with them;
    - it calls no array method that computes (``MATHS_METHODS``: reductions, reshapes, rounding,
      clipping, sorting, FFTs); ``astype``, ``min``/``max`` (range checks), ``tolist`` and the like are
      plumbing;
    - it has no loop over an index range (pixel and crop loops are library code) and no ``@``;
    - it does no arithmetic on computed values: a ``+ - * / // % **`` whose two operands are both
      other than literals (``a * b``, ``gray * step``); one literal side is a unit conversion for a
      message (``f * 1e3``), a path (``out / "manifest.json"``) or a repetition (``[p] * 2``).
    """
    offenders = {}
    known = set(all_modules())
    for path in sorted(RECIPES.glob("*.py")):
        found = recipe_findings(path, known)
        if found:
            offenders[path.stem] = found
    assert not offenders, offenders


def test_the_design_recipes_do_no_arithmetic_and_run_is_short():
    """The two design recipes: their maths lives in :mod:`labflow.design` and ``run`` is at most 60 lines."""
    for stem in ("design_hologram", "design_imaging"):
        path = RECIPES / f"{stem}.py"
        assert _arithmetic(recipe_findings(path)) == [], stem
        run = next(n for n in ast.parse(path.read_text()).body
                   if isinstance(n, ast.FunctionDef) and n.name == "run")
        assert run.end_lineno - run.lineno + 1 <= 60, (stem, run.end_lineno - run.lineno + 1)


def test_recipes_holds_recipes_only():
    """Every module in labflow/recipes is a registered recipe; what runs them lives in ``_runtime``,
    so the rule above cannot be dodged by a helper module that no registry entry names."""
    from labflow.recipes._runtime.registry import RECIPES as REGISTERED

    registered = {module.rsplit(".", 1)[1] for module in REGISTERED.values()}
    assert {p.stem for p in RECIPES.glob("*.py")} - {"__init__"} == registered
    assert {p.name for p in RECIPES.iterdir() if p.is_dir() and p.name != "__pycache__"} == {"_runtime"}
    assert all(re.fullmatch(r"labflow\.recipes\.\w+", m) for m in REGISTERED.values())


def test_the_recipe_rule_finds_what_it_states(tmp_path):
    """The checker itself: each kind of finding on a small module, and none on plumbing."""
    bad = tmp_path / "bad.py"
    bad.write_text("import cv2\nimport numpy as np\nfrom labflow.recipes.layout_import import read\n"
                   "from labflow.recipes._runtime.runner import RunContext\n"
                   "def run(ctx, p):\n    z = np.rint(x)\n    y = x.mean(axis=0)\n"
                   "    for i in range(3):\n        pass\n    w = [a for a in range(2)]\n    v = a @ b\n"
                   "    ok = np.stack([np.asarray(x, np.float32)]).astype(np.uint16).max()\n"
                   "    t = torch.as_tensor(x); u = math.sqrt(2)\n"
                   "    from labflow.recipes import design_lens\n"  # 14
                   "    from . import afm_level\n"  # 15: relative
                   "    m = importlib.import_module('labflow.recipes.simulate_psf')\n"  # 16
                   "    r = 1.22 * wavelength * f / d\n"  # 17: two findings, the outer and the inner product
                   "    s = p.focal_length_m * 1e3; q = out / 'manifest.json'; c = [p.pitch] * 2\n"
                   "    total += step\n"  # 19
                   "    n = len(a) - 1; label = 'x' + name\n")
    found = recipe_findings(bad)
    assert [f.split(" ", 1)[1] for f in found] == [
        "imports cv2", "imports the recipe module labflow.recipes.layout_import", "calls np.rint",
        "calls .mean()", "loops over an index range", "loops over an index range", "multiplies matrices",
        "calls math.sqrt", "imports the recipe module labflow.recipes.design_lens",
        "imports the recipe module labflow.recipes.afm_level",
        "imports the recipe module labflow.recipes.simulate_psf",
        "computes 1.22 * wavelength * f / d", "computes 1.22 * wavelength * f",
        "computes total += step"], found
