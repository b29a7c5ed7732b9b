"""The package layout, read from the source with ``ast``: import direction, layers, cycles, sizes.

Rules (docs/architecture.md): dependencies point one way, ``planning -> learn -> sonarsim``; no two
of our modules import each other, directly or through others; planning proper (paths, surveys,
metrics, the policy adapter) loads neither torch nor Warp, not even through our own modules; inside
``learn`` every module lives in one layer folder and imports no layer above its own; every name a
package or module of ``learn`` declares in ``__all__`` imports. No module over 600 lines, as a
guide: split by concept, not by count.

The graph holds every import statement, at module level or inside a function (a deferred import
is still a dependency), except those under ``if TYPE_CHECKING:`` (which the learn checks count too).
``from pkg import name`` points at ``pkg.name`` when that is a module, at the module a lazy
``__init__`` maps ``name`` to (``_HOME``), and at ``pkg`` otherwise. Importing ``a.b.c`` also runs
``a/__init__`` and ``a/b/__init__``: those parent edges count for what a module loads, not for
cycles.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sonarsim", "learn", "planning")
#: Python outside the packages that the size limits cover too.
OTHER_CODE = ("benchmarks", "scripts")
HEAVY = frozenset({"torch", "torchvision", "torch_geometric", "warp"})
#: planning proper: paths, surveys, metrics, configs, errors and the view-policy adapter.
PLANNING_PROPER = (
    "planning",
    "planning.asr",
    "planning.config",
    "planning.dubins",
    "planning.errors",
    "planning.lawnmower",
    "planning.metrics",
    "planning.oid_legs",
    "planning.policies",
    "planning.sr",
    "planning.survey",
    "planning.survey_model",
)
#: torch- and Warp-free shared plumbing, and the harness package itself (its modules load torch when used).
LIGHT_BASE = ("sonarsim", "sonarsim.core.errors", "sonarsim.core.atomic", "sonarsim.core.provenance", "planning.evaluation")
MAX_MODULE_LINES = 600
#: learn's layers, lowest first: a module may import its own layer and those before it.
LEARN_LAYERS = ("core", "dataset", "classifiers", "rl", "analysis", "cli")
#: learn modules outside the layers: the package's facade and ``python -m learn``.
LEARN_TOP = ("learn", "learn.__main__")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@lru_cache(maxsize=None)
def _modules() -> dict[str, Path]:
    """Every module of our packages, by dotted name."""
    found = {}
    for package in PACKAGES:
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            found[_module_name(path)] = path
    return found


def _is_package(name: str) -> bool:
    return _modules()[name].name == "__init__.py"


def _lazy_homes(name: str) -> dict[str, str]:
    """A lazy ``__init__``'s ``_HOME`` map (symbol -> submodule), or {}."""
    tree = ast.parse(_modules()[name].read_text())
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else None
        if isinstance(target, ast.Name) and target.id == "_HOME" and isinstance(node.value, ast.Dict):
            return {k.value: v.value for k, v in zip(node.value.keys, node.value.values)}
    return {}


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(child) for stmt in node.body for child in ast.walk(stmt))
    return skipped


def _resolve_from(name: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = name.split(".") if _is_package(name) else name.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(importer: str, node: ast.AST) -> list[str]:
    """Dotted names that one import statement loads (ours resolved to modules, others as written)."""
    modules = _modules()
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    source = _resolve_from(importer, node)
    if source not in modules:
        return [source]
    homes = _lazy_homes(source) if _is_package(source) else {}
    out = []
    for alias in node.names:
        if f"{source}.{alias.name}" in modules:
            out.append(f"{source}.{alias.name}")
        elif alias.name in homes:
            out.append(f"{source}.{homes[alias.name]}")
        else:
            out.append(source)
    return out


@lru_cache(maxsize=None)
def _imports(name: str, type_checking: bool = False) -> tuple[frozenset[str], frozenset[str]]:
    """(our modules, external top-level packages) that ``name`` imports directly; with
    ``type_checking``, the imports under ``if TYPE_CHECKING:`` too."""
    tree = ast.parse(_modules()[name].read_text())
    skipped = set() if type_checking else _type_checking_nodes(tree)
    ours, external = set(), set()
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)) or id(node) in skipped:
            continue
        for target in _targets(name, node):
            top = target.split(".")[0]
            if top in PACKAGES:
                # `import a.b.c` where a.b.c is not a module (an attribute): keep its longest module
                while target not in _modules():
                    target = target.rsplit(".", 1)[0]
                if target != name:
                    ours.add(target)
            elif top:
                external.add(top)
    return frozenset(ours), frozenset(external)


def _parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _loaded(name: str) -> tuple[set[str], set[str]]:
    """Our modules and external packages that importing ``name`` loads, parents included."""
    seen, external, todo = set(), set(), [name, *_parents(name)]
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        ours, ext = _imports(module)
        external |= ext
        for target in ours:
            todo.extend([target, *_parents(target)])
    return seen, external


def _heavy_path(name: str) -> str | None:
    """One chain of imports from ``name`` to torch or Warp, or None."""
    parent = {name: None}
    todo = [name, *_parents(name)]
    for p in _parents(name):
        parent[p] = name
    while todo:
        module = todo.pop(0)
        ours, external = _imports(module)
        heavy = sorted(external & HEAVY)
        if heavy:
            chain, node = [heavy[0]], module
            while node is not None:
                chain.append(node)
                node = parent[node]
            return " <- ".join(chain)
        for target in sorted(ours):
            for step in (target, *_parents(target)):
                if step not in parent:
                    parent[step] = module
                    todo.append(step)
    return None


def _cycles(package: str | None = None, type_checking: bool = False) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted: of all our
    modules, or of ``package``'s alone; with ``type_checking``, type-only imports count too."""
    names = [name for name in _modules() if package is None or name.split(".")[0] == package]
    return _strong_components({name: sorted(t for t in _imports(name, type_checking)[0] if t in names)
                               for name in names})


def _strong_components(graph: dict[str, list[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node of ``graph`` (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for name in sorted(graph):
        if name not in index:
            visit(name)
    return sorted(found)


def _code_files() -> list[Path]:
    files = [path for path in _modules().values()]
    for folder in OTHER_CODE:
        files.extend(sorted((REPO_ROOT / folder).rglob("*.py")))
    return files


def test_the_graph_sees_known_edges():
    """The parser finds imports of every form: relative, lazy-package symbols, deferred, external."""
    assert "planning.dubins" in _imports("planning.lawnmower")[0]
    assert "sonarsim.core.errors" in _imports("sonarsim.cli")[0]
    assert "learn.classifiers.avg" in _imports("learn.classifiers.gmvatr")[0]
    assert "warp" in _loaded("sonarsim.oid.render")[1]
    assert "torch" in _loaded("learn.classifiers.avg")[1]
    # `from sonarsim import SideScanRenderer` reaches the renderer through the lazy map
    assert _targets("x", ast.parse("from sonarsim import SideScanRenderer").body[0]) == ["sonarsim.oid.render"]


def _top_level_names(name: str) -> set[str]:
    tree = ast.parse(_modules()[name].read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


@pytest.mark.parametrize("package", ["sonarsim", "learn"])
def test_lazy_package_maps_name_real_homes(package):
    """Every symbol a lazy ``__init__`` hands out (``_HOME``) is defined in the module it names, and
    ``__all__`` lists exactly those symbols (plus ``__version__``)."""
    homes = _lazy_homes(package)
    assert homes
    missing = [f"{symbol} -> {package}.{home}" for symbol, home in sorted(homes.items())
               if f"{package}.{home}" not in _modules() or symbol not in _top_level_names(f"{package}.{home}")]
    assert missing == []
    exported = importlib.import_module(package).__all__
    assert sorted(set(exported) - {"__version__"}) == sorted(homes)


def test_no_import_cycles():
    """No two of our modules depend on each other, directly or through others."""
    assert _cycles() == []


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        pytest.param("sonarsim", ("learn", "planning"), id="sonarsim"),
        pytest.param("learn", ("planning",), id="learn"),
    ],
)
def test_dependencies_point_one_way(package, forbidden):
    """sonarsim imports neither learn nor planning; learn does not import planning."""
    wrong = [
        f"{name} -> {target}"
        for name in _modules()
        if name.split(".")[0] == package
        for target in _imports(name)[0]
        if target.split(".")[0] in forbidden
    ]
    assert wrong == []


def test_planning_proper_does_not_import_the_evaluation_harness():
    """planning proper (and the planning package itself) reach nothing of planning.evaluation."""
    wrong = {name: sorted(m for m in _loaded(name)[0] if m.startswith("planning.evaluation"))
             for name in PLANNING_PROPER}
    assert {name: found for name, found in wrong.items() if found} == {}


@pytest.mark.parametrize("name", [*PLANNING_PROPER, *LIGHT_BASE])
def test_light_modules_load_no_torch_and_no_warp(name):
    """Planning proper and the shared plumbing reach neither torch nor Warp through any import."""
    assert _heavy_path(name) is None


def test_light_modules_load_no_torch_and_no_warp_at_run_time():
    """The same holds for a real interpreter: importing them leaves torch and warp unloaded."""
    code = (
        "import sys\n"
        f"for name in {[*PLANNING_PROPER, *LIGHT_BASE]!r}: __import__(name)\n"
        "print(sorted(m for m in ('torch', 'warp', 'torch_geometric') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_no_module_over_600_lines():
    """Every module outside tests/ stays at or under 600 lines (a guide: past it, look for a second
    concept in the module)."""
    long = [f"{path.relative_to(REPO_ROOT)} ({n} lines)" for path in _code_files()
            if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES]
    assert long == []


def _learn_layer(name: str) -> str | None:
    """The layer of a learn module (``learn.rl.dqn`` -> ``rl``), or None for the package's top."""
    return None if name in LEARN_TOP else name.split(".")[1]


def test_learn_modules_live_in_a_layer():
    """Every module of learn sits in one of its layer folders (only the facade and ``__main__`` do not)."""
    stray = [name for name in _modules() if name.split(".")[0] == "learn"
             and name not in LEARN_TOP and name.split(".")[1] not in LEARN_LAYERS]
    assert stray == []
    assert all(f"learn.{layer}" in _modules() for layer in LEARN_LAYERS)


def test_learn_has_no_import_cycle_counting_lazy_and_type_only_imports():
    """No two learn modules depend on each other, counting imports inside functions and under
    ``if TYPE_CHECKING:`` (a type-only import still says the two modules belong together)."""
    assert _cycles("learn", type_checking=True) == []


def test_the_learn_cycle_check_sees_type_only_imports():
    """The type-only import of learn.rl.vqf is in the graph that the cycle check reads, and not in
    the one the run-time checks read."""
    assert "learn.classifiers.features" in _imports("learn.rl.vqf", type_checking=True)[0]
    assert "learn.classifiers.features" not in _imports("learn.rl.vqf")[0]


def test_no_upward_import_between_learn_layers():
    """A learn module imports only modules of its own layer or of the layers before it (counting
    lazy and type-only imports); nothing inside the layers imports the facade ``learn``."""
    rank = {layer: index for index, layer in enumerate(LEARN_LAYERS)}
    wrong = []
    for name in _modules():
        if name.split(".")[0] != "learn" or name in LEARN_TOP:
            continue
        for target in _imports(name, type_checking=True)[0]:
            if target.split(".")[0] != "learn":
                continue
            layer = _learn_layer(target)
            if layer is None or rank[layer] > rank[_learn_layer(name)]:
                wrong.append(f"{name} -> {target}")
    assert wrong == []


def _declared(name: str) -> list[str] | None:
    """The names of a module's literal ``__all__``, or None without one."""
    for node in ast.parse(_modules()[name].read_text()).body:
        if (isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets)
                and isinstance(node.value, (ast.List, ast.Tuple))):
            return [element.value for element in node.value.elts]
    return None


def test_every_learn_package_declares_its_api():
    """learn and each of its layers list their public names (the layers: their modules) in ``__all__``."""
    missing = [name for name in ("learn", *(f"learn.{layer}" for layer in LEARN_LAYERS)) if not _declared(name)]
    assert missing == []


def test_every_name_in_learn_all_imports():
    """Each name in each ``__all__`` of learn (packages and modules) is there once imported: a
    module's attribute, or a submodule of a package."""
    broken = []
    for name in sorted(_modules()):
        declared = _declared(name) if name.split(".")[0] == "learn" and name != "learn.__main__" else None
        if not declared:
            continue
        module = importlib.import_module(name)
        for symbol in declared:
            try:
                getattr(module, symbol)
            except AttributeError:
                try:
                    importlib.import_module(f"{name}.{symbol}")
                except ModuleNotFoundError:
                    broken.append(f"{name}.{symbol}")
    assert broken == []


#: The tracked tree's budget (the lean-repository issue): code, docs, results and the shipped assets.
MAX_TRACKED_BYTES = 16 * 2**20
#: Folders whose files must not be byte copies of another tracked file: results record what a
#: command wrote once, assets are shipped once; a figure shown in the docs lives in docs/images/.
NO_COPIES_UNDER = ("results/", "assets/")


def _tracked_files() -> list[str] | None:
    """Paths of the tracked files present in the work tree, or None outside a git checkout."""
    try:
        done = subprocess.run(["git", "ls-files", "-z"], cwd=REPO_ROOT, capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return None
    return [name for name in done.stdout.decode().split("\0") if name and (REPO_ROOT / name).is_file()]


def _byte_copies(root: Path, names: list[str]) -> list[tuple[str, str]]:
    """Pairs of files with the same bytes where at least one lies under :data:`NO_COPIES_UNDER`."""
    import hashlib

    first: dict[tuple[int, str], str] = {}
    pairs = []
    for name in sorted(names):
        path = root / name
        key = (path.stat().st_size, hashlib.sha256(path.read_bytes()).hexdigest())
        if key in first and (name.startswith(NO_COPIES_UNDER) or first[key].startswith(NO_COPIES_UNDER)):
            pairs.append((first[key], name))
        first.setdefault(key, name)
    return pairs


def test_byte_copy_scan_finds_a_copy(tmp_path):
    """The scan below reports a results file that repeats a shipped asset, and nothing else."""
    for name, data in {"assets/a.json": b"{}", "results/r/a.json": b"{}", "results/r/b.json": b"[]",
                       "docs/x.md": b"x", "learn/y.md": b"x"}.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(data)
    names = [p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()]
    assert _byte_copies(tmp_path, names) == [("assets/a.json", "results/r/a.json")]


def test_no_byte_copies_under_results_and_assets():
    """No file under results/ or assets/ has the same bytes as another tracked file (a sidecar shipped
    in assets/ is not copied into results/, a docs figure is not kept twice)."""
    names = _tracked_files()
    if names is None:
        names = [p.relative_to(REPO_ROOT).as_posix() for folder in NO_COPIES_UNDER
                 for p in (REPO_ROOT / folder).rglob("*") if p.is_file() and "__pycache__" not in p.parts]
    assert _byte_copies(REPO_ROOT, names) == []


def test_tracked_tree_is_at_most_16_mib():
    """The files git tracks (``git ls-files``) add up to at most 16 MiB."""
    names = _tracked_files()
    if names is None:
        pytest.skip("not a git checkout")
    sizes = sorted(((REPO_ROOT / name).stat().st_size, name) for name in names)
    total = sum(size for size, _ in sizes)
    assert total <= MAX_TRACKED_BYTES, (f"tracked files hold {total / 2**20:.2f} MiB, over 16 MiB; largest: "
                                        + ", ".join(f"{name} ({size / 2**20:.2f} MiB)" for size, name in sizes[-5:]))


# ----- sonarsim and planning: layers, cycles with every import, the declared API -----------------

#: sonarsim's layers, lowest first: a module may import its own layer and those below it, never one
#: above (docs/architecture.md). The package root is the lazy public facade: at load it imports
#: ``sonarsim.core`` alone, and each name it hands out counts as an import of the name's home.
SONARSIM_LAYERS = (
    ("core", ("sonarsim", "sonarsim.core")),
    ("physics", ("sonarsim.physics",)),
    ("world", ("sonarsim.world",)),
    ("oid", ("sonarsim.oid",)),
    ("dataset", ("sonarsim.dataset",)),
    ("survey", ("sonarsim.survey",)),
    ("real", ("sonarsim.real",)),
    ("diff", ("sonarsim.diff",)),
    ("cli", ("sonarsim.cli", "sonarsim.__main__")),
)
#: planning's layers, lowest first: planning proper, the evaluation harness on top of it, the CLI.
PLANNING_LAYERS = (
    ("proper", ("planning",)),
    ("evaluation", ("planning.evaluation",)),
    ("cli", ("planning.cli", "planning.__main__")),
)
SIM_PACKAGES = ("sonarsim", "planning")
#: The packages that declare a public API (``__all__``); ``planning.evaluation``'s modules are its API.
API_PACKAGES = ("sonarsim", "sonarsim.dataset", "planning")


def _layer_of(name: str, layers) -> int:
    """Index of the layer holding module ``name`` (its longest matching prefix)."""
    best, best_len = None, -1
    for index, (_, prefixes) in enumerate(layers):
        for prefix in prefixes:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    assert best is not None, f"{name} is in no layer"
    return best


def _our_imports_in(tree: ast.AST, importer: str) -> frozenset[str]:
    """Our modules that the import statements of ``tree`` (the source of ``importer``) load, every
    statement counted: at module level, deferred into a function, or under ``if TYPE_CHECKING:``."""
    ours = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            for target in _targets(importer, node):
                if target.split(".")[0] in PACKAGES:
                    while target not in _modules():
                        target = target.rsplit(".", 1)[0]
                    if target != importer:
                        ours.add(target)
    return frozenset(ours)


@lru_cache(maxsize=None)
def _imports_every_kind(name: str) -> frozenset[str]:
    """Our modules that ``name`` imports by any statement (see ``_our_imports_in``)."""
    return _our_imports_in(ast.parse(_modules()[name].read_text()), name)


def test_every_module_of_sonarsim_and_planning_sits_in_one_declared_layer():
    """The layer tables cover every module (a new folder must be given its place), and each layer
    folder's ``__init__`` says in its docstring what lives there."""
    for package, layers in (("sonarsim", SONARSIM_LAYERS), ("planning", PLANNING_LAYERS)):
        for name in _modules():
            if name.split(".")[0] == package:
                _layer_of(name, layers)
        for _, prefixes in layers:
            for prefix in prefixes:
                if prefix in _modules() and _is_package(prefix):
                    doc = ast.get_docstring(ast.parse(_modules()[prefix].read_text()))
                    assert doc and len(doc.split()) >= 12, f"{prefix}/__init__.py needs its one-paragraph docstring"


@pytest.mark.parametrize(("package", "layers"), [pytest.param("sonarsim", SONARSIM_LAYERS, id="sonarsim"),
                                                 pytest.param("planning", PLANNING_LAYERS, id="planning")])
def test_no_upward_import_between_layers(package, layers):
    """No module imports a layer above its own, by any import (deferred and type-only ones too)."""
    wrong = []
    for name in _modules():
        if name.split(".")[0] != package:
            continue
        for target in _imports_every_kind(name):
            if target.split(".")[0] == package and _layer_of(target, layers) > _layer_of(name, layers):
                wrong.append(f"{name} ({layers[_layer_of(name, layers)][0]}) -> {target} "
                             f"({layers[_layer_of(target, layers)][0]})")
    assert wrong == []


def test_upward_import_check_sees_deferred_and_type_only_imports():
    """The layer and cycle checks read imports inside functions and under TYPE_CHECKING, which the
    load-time graph leaves out: they are not blind to the imports a module defers."""
    code = ("from typing import TYPE_CHECKING\n"
            "if TYPE_CHECKING:\n    from sonarsim.cli import build_parser\n"
            "def f():\n    from sonarsim.survey import store\n")
    found = _our_imports_in(ast.parse(code), "sonarsim.core.errors")
    assert found == {"sonarsim.cli", "sonarsim.survey.store"}
    # a real deferred import: the CLI loads the swath subcommand inside build_parser
    assert "sonarsim.cli.swath" in _imports_every_kind("sonarsim.cli")


def test_no_import_cycle_in_sonarsim_or_planning_counting_every_import():
    """No two modules of sonarsim and planning depend on each other through any chain of imports,
    deferred and type-only ones included."""
    names = [n for n in _modules() if n.split(".")[0] in SIM_PACKAGES]
    graph = {n: sorted(t for t in _imports_every_kind(n) if t.split(".")[0] in SIM_PACKAGES) for n in names}
    assert _strong_components(graph) == []


@pytest.mark.parametrize("package", API_PACKAGES)
def test_declared_api_is_importable_with_one_path_per_name(package):
    """Every name a package's ``__all__`` declares imports from it; a name is declared by one
    package only (one import path per name); no declared name is a private module's."""
    module = importlib.import_module(package)
    declared = list(module.__all__)
    assert len(declared) == len(set(declared))
    missing = [name for name in declared if not hasattr(module, name)]
    assert missing == []
    for name in declared:
        home = getattr(getattr(module, name), "__module__", None) or ""
        assert not any(part.startswith("_") and part != "__init__" for part in home.split(".")[1:]), (name, home)


def test_one_import_path_per_public_name():
    """No name is declared by two of the packages' ``__all__`` (sonarsim, sonarsim.dataset,
    planning): the one ConfigError is ``sonarsim.ConfigError``."""
    seen: dict[str, str] = {}
    twice = []
    for package in API_PACKAGES:
        for name in importlib.import_module(package).__all__:
            if name in seen and name != "__version__":
                twice.append(f"{name}: {seen[name]} and {package}")
            seen.setdefault(name, package)
    assert twice == []
    import planning

    assert not hasattr(planning, "ConfigError") or planning.ConfigError is importlib.import_module("sonarsim").ConfigError


def test_sonarsim_and_planning_use_absolute_imports():
    """Modules of sonarsim and planning import our modules by their full path (no relative import),
    so a module reads the same wherever it sits and a moved module's imports mean what they say."""
    relative = []
    for name, path in _modules().items():
        if name.split(".")[0] in SIM_PACKAGES:
            tree = ast.parse(path.read_text())
            relative += [f"{name}:{node.lineno}" for node in ast.walk(tree)
                         if isinstance(node, ast.ImportFrom) and node.level > 0]
    assert relative == []


#: Modules that know flags: the command lines.
CLI_MODULES = ("sonarsim.cli", "learn.cli", "planning.cli", "sonarsim.diff.cli")
#: Flags a library ``raise`` may still name, as (module, text in the message): each is a whole command
#: the user is told to type, never a flag of the command that failed.
RAISED_FLAGS_KEPT = {
    ("learn.analysis.preregistration", "--settings"): "the whole `python -m learn preregister` command to run",
    ("learn.analysis.preregistration", "--out"): "the whole `python -m learn preregister` command to run",
    ("planning.evaluation.survey_views", "--rows"): "the whole `python -m planning survey-views` command to run",
    ("sonarsim.dataset._ray", "--head"): "the whole `ray start --head` command that starts a cluster",
    ("learn.classifiers.features", "--no-features"): "the whole `python -m learn export-features` command to rerun",
    ("learn.analysis.headroom", "--no-features"): "the whole `python -m learn export-features` command to rerun",
    ("learn.analysis.paired", "--no-subset-probs"): "the whole `python -m learn export-features` command to rerun",
    ("planning.evaluation.assets", "--no-features"): "the whole `python -m learn export-features` command to rerun",
    ("planning.evaluation.assets", "--no-subset-probs"): "the whole `python -m learn export-features` command to rerun",
}


def _raised_flags(tree: ast.AST):
    """(line, flag) of each ``--flag`` in a string constant or f-string inside a ``raise``."""
    import re

    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            for inner in ast.walk(node.exc):
                if isinstance(inner, ast.Constant) and isinstance(inner.value, str):
                    for flag in re.findall(r"(?<![\w-])--[a-z][a-z-]+", inner.value):
                        yield inner.lineno, flag


def test_library_errors_name_fields_not_flags():
    """No module outside the command lines raises an error whose text names a ``--flag``: the library
    names the config field, and the CLI writes it as its flag (``ProjectError.fields``, ``FIELD_FLAGS``,
    ``learn.cli.base.fields_as_flags``)."""
    found = []
    for name, path in _modules().items():
        if any(name == cli or name.startswith(cli + ".") or name.startswith(cli + "_") for cli in CLI_MODULES):
            continue
        for line, flag in _raised_flags(ast.parse(path.read_text())):
            if (name, flag) not in RAISED_FLAGS_KEPT:
                found.append(f"{name}:{line}: {flag}")
    assert found == []


HEAVY_OPTIONAL = ("torch_geometric", "pgmpy", "ray")
"""Heavy dependencies that each package imports in one module only, so a missing one fails in one place."""


def _modules_importing(package: str, dependency: str) -> list[str]:
    """The modules of ``package`` with any import statement of ``dependency`` (at module level,
    deferred into a function, or under ``if TYPE_CHECKING:``)."""
    found = []
    for name, path in _modules().items():
        if name.split(".")[0] != package:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                roots = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                roots = [(node.module or "").split(".")[0]]
            else:
                continue
            if dependency in roots:
                found.append(name)
                break
    return sorted(found)


@pytest.mark.parametrize("dependency", HEAVY_OPTIONAL)
@pytest.mark.parametrize("package", PACKAGES)
def test_each_heavy_optional_dependency_is_imported_in_one_module_per_package(package, dependency):
    """torch_geometric, pgmpy and ray: at most one module of each package imports each."""
    assert len(_modules_importing(package, dependency)) <= 1, _modules_importing(package, dependency)


@pytest.mark.parametrize("package", ("learn", "planning"))
def test_warp_is_imported_in_at_most_one_module_of_learn_and_planning(package):
    """Warp is the simulator's; above it, learn and planning each import it in one place at most."""
    assert len(_modules_importing(package, "warp")) <= 1, _modules_importing(package, "warp")


def test_heavy_import_scan_sees_deferred_and_module_level_imports():
    """The scan finds the known homes: a module-level import and imports inside functions."""
    assert _modules_importing("learn", "torch_geometric") == ["learn.classifiers._pyg"]
    assert _modules_importing("learn", "pgmpy") == ["learn.classifiers.imvp"]
    assert _modules_importing("sonarsim", "ray") == ["sonarsim.dataset._ray"]
