"""The shape of the code: pure cores, a thin CLI, every package shipped, cheap imports."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from labflow.compat import tomllib

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "labflow"
CORES = ["optics", "litho", "afm", "capture", "io", "design", "handoff"]


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_core_modules_never_import_the_store_or_the_cli():
    offenders = []
    for core in CORES:
        for path in (PKG / core).rglob("*.py"):
            bad = {n for n in _imports(path) if re.match(r"labflow\.(store|cli|recipes)\b", n)}
            if bad:
                offenders.append(f"{path.relative_to(ROOT)}: {sorted(bad)}")
    assert not offenders


def test_cli_does_no_maths():
    for path in (PKG / "cli").glob("*.py"):
        imports = _imports(path)
        assert not {"numpy", "torch", "scipy", "cv2"} & {n.split(".")[0] for n in imports}, path


def test_every_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.rglob("__init__.py")}
    assert found <= listed, f"add to pyproject [tool.setuptools] packages: {sorted(found - listed)}"


def test_every_dataset_writer_sets_units():
    """Every h5py create_dataset call in the library is followed by a units attribute."""
    for path in PKG.rglob("*.py"):
        text = path.read_text()
        for m in re.finditer(r"(\w+) = [\w.\[\]\"]+\.create_dataset\(", text):
            assert f'{m.group(1)}.attrs["units"]' in text, f"{path}: dataset {m.group(1)} lacks @units"


# ------------------------------------------------------------------------------ thin recipes

RECIPES = PKG / "recipes"
RECIPE_INFRASTRUCTURE = {"__init__", "checkpoints", "cross_tables", "inputs", "params", "registry", "runner"}
"""Modules of ``labflow/recipes`` that are not recipes: what every recipe may import."""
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
NOT_YET_THIN: set[str] = set()  # recipe modules excused from the rule while they are moved (none now)


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return node.id if isinstance(node, ast.Name) else ""


def recipe_findings(path: Path) -> list[str]:
    """Where a recipe module does more than wire records (see :func:`test_recipes_only_wire_records`)."""
    tree = ast.parse(path.read_text())
    found: list[str] = []
    for node in ast.walk(tree):
        where = f"{path.name}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for name in names:
                if name.startswith(NUMERICAL_IMPORTS):
                    found.append(f"{where} imports {name}")
                recipe = re.fullmatch(r"labflow\.recipes\.(\w+)", name)
                if recipe and recipe.group(1) not in RECIPE_INFRASTRUCTURE:
                    found.append(f"{where} imports the recipe module {name}")
        elif isinstance(node, ast.Call):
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
    return sorted(found, key=lambda f: int(f.split(":")[1].split()[0]))


def test_recipes_only_wire_records():
    """A recipe reads records, calls the library and stores records; the maths and the drawing live in
    the library, where they are tested on their own. Checked on the syntax of every recipe module:

    - it imports no other recipe module (only the infrastructure: runner, registry, params, inputs);
    - it imports no numerical or drawing library (cv2, scipy, matplotlib, PIL, skimage, tifffile,
      torch.nn, torch.fft, numpy.fft, numpy.linalg);
    - its numpy, torch and math calls are array plumbing only: making, stacking and converting arrays
      (``PLUMBING_CALLS``), not computing with them;
    - it calls no array method that computes (``MATHS_METHODS``: reductions, reshapes, rounding,
      clipping, sorting, FFTs); ``astype``, ``min``/``max`` (range checks), ``tolist`` and the like are
      plumbing;
    - it has no loop over an index range (pixel and crop loops are library code) and no ``@``.

    Arithmetic on arrays (``gray * step``) is not visible to a syntax check: reviews hold recipes to
    the same rule there.
    """
    offenders = {}
    for path in sorted(RECIPES.glob("*.py")):
        if path.stem not in NOT_YET_THIN:
            found = recipe_findings(path)
            if found:
                offenders[path.stem] = found
    assert not offenders, offenders


def test_every_recipe_module_is_registered_or_infrastructure():
    """A module in labflow/recipes is a registered recipe or named infrastructure, so the rule above
    cannot be dodged by a helper module that no registry entry names."""
    from labflow.recipes._runtime.registry import RECIPES as REGISTERED

    registered = {module.rsplit(".", 1)[1] for module in REGISTERED.values()}
    assert {p.stem for p in RECIPES.glob("*.py")} <= registered | RECIPE_INFRASTRUCTURE


def test_the_recipe_rule_finds_what_it_states(tmp_path):
    """The checker itself: each kind of finding on a small module, and none on plumbing."""
    bad = tmp_path / "bad.py"
    bad.write_text("import cv2\nimport numpy as np\nfrom labflow.recipes.layout_import import read\n"
                   "from labflow.recipes._runtime.runner import RunContext\n"
                   "def run(ctx, p):\n    z = np.rint(x)\n    y = x.mean(axis=0)\n"
                   "    for i in range(3):\n        pass\n    w = [a for a in range(2)]\n    v = a @ b\n"
                   "    ok = np.stack([np.asarray(x, np.float32)]).astype(np.uint16).max()\n"
                   "    t = torch.as_tensor(x); u = math.sqrt(2)\n")
    found = recipe_findings(bad)
    assert [f.split(" ", 1)[1] for f in found] == [
        "imports cv2", "imports the recipe module labflow.recipes.layout_import", "calls np.rint",
        "calls .mean()", "loops over an index range", "loops over an index range", "multiplies matrices",
        "calls math.sqrt"], found
