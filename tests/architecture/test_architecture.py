"""The layout rules, read from the source (AST only: nothing of the project is imported).

1. No import circles among the project's modules (particles, continuum, inverse, suspflow),
   counting every import: module level and inside functions, absolute and relative, and
   ``importlib.import_module("literal")``.
2. The dependency rule (README.md, "What it does"): continuum imports nothing of the project;
   inverse imports only continuum; particles imports only continuum's data layer
   (:data:`PARTICLES_MAY_IMPORT`); no engine imports the application layer (suspflow);
   continuum never imports torch or numba; particles imports torch only in its torch backend
   modules (a module whose dotted name has a part starting with ``torch``, e.g. ``torch_fcm``),
   and ``import particles`` loads none of them.
3. No function or method in the engines is longer than :data:`MAX_LINES` lines (``def`` line to
   its last line) unless its docstring says why: it contains :data:`LONG_MARKER` followed by
   the reason (three words at least).

A failure lists exactly what breaks a rule, with the file and line of each import or function.
The file lives in tests/architecture/, not in tests/ (tests/README.md: a test file in tests/ puts
that folder on sys.path, where continuum/, inverse/ and particles/ would shadow the packages).
"""

import ast
import re
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("particles", "continuum", "inverse", "suspflow")
ENGINES = ("particles", "continuum", "inverse")
APP = "suspflow"
PARTICLES_MAY_IMPORT = (
    "continuum.conservation",
    "continuum.files",
    "continuum.h5format",
    "continuum.profiles",
    "continuum.progress",
    "continuum.settings",
)
MAX_LINES = 80
LONG_MARKER = "Long because:"


class Import:
    """One import statement's target: a project module or the top-level name of another package."""

    def __init__(self, source, target, line, module_level, project):
        self.source, self.target, self.line = source, target, line
        self.module_level, self.project = module_level, project

    def where(self, modules):
        level = "module level" if self.module_level else "in a function"
        return f"{modules[self.source].relative_to(ROOT)}:{self.line} ({level})"


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@lru_cache(maxsize=None)
def _modules():
    """Dotted name -> file, for every module of the project's packages."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "__pycache__" not in path.parts:
                found[_module_name(path)] = path
    return found


@lru_cache(maxsize=None)
def _trees():
    return {name: ast.parse(path.read_text(), filename=str(path)) for name, path in _modules().items()}


def _project_module(dotted):
    """The longest prefix of ``dotted`` that is a project module (None if outside the project)."""
    modules = _modules()
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in modules:
            return name
    return None


def _resolve_relative(source, level, module):
    base = source if _modules()[source].name == "__init__.py" else source.rpartition(".")[0]
    for _ in range(level - 1):
        base = base.rpartition(".")[0]
    return f"{base}.{module}" if module else base


def _targets(source, node):
    """The dotted names an import node loads."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if isinstance(node, ast.ImportFrom):
        base = _resolve_relative(source, node.level, node.module) if node.level else node.module
        if _project_module(base) is None:
            return [base]
        return [f"{base}.{alias.name}" if f"{base}.{alias.name}" in _modules() else base for alias in node.names]
    func = node.func  # importlib.import_module("literal")
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
    if name == "import_module" and node.args and isinstance(node.args[0], ast.Constant):
        if isinstance(node.args[0].value, str) and not node.args[0].value.startswith("."):
            return [node.args[0].value]
    return []


def _walk(source, node, in_function, out):
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.Import, ast.ImportFrom, ast.Call)):
            for dotted in _targets(source, child):
                project = _project_module(dotted)
                target = project or dotted.split(".")[0]
                out.append(Import(source, target, child.lineno, not in_function, project is not None))
        nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        _walk(source, child, nested, out)


@lru_cache(maxsize=None)
def _imports():
    out = []
    for name, tree in _trees().items():
        _walk(name, tree, False, out)
    return tuple(out)


def _engine(module):
    return module.split(".")[0]


def _edges():
    """source -> {target: first Import}, project modules only, self-imports left out."""
    graph = {name: {} for name in _modules()}
    for imp in _imports():
        if imp.project and imp.target != imp.source:
            graph[imp.source].setdefault(imp.target, imp)
    return graph


def _strong_components(graph):
    """Tarjan's strongly connected components (iterative), largest first."""
    index, low, stack, on_stack, components, counter = {}, {}, [], set(), [], [0]
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = set()
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.add(member)
                        if member == node:
                            break
                    components.append(component)
            elif child not in index:
                index[child] = low[child] = counter[0]
                counter[0] += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return sorted((c for c in components if len(c) > 1), key=lambda c: (-len(c), min(c)))


def _cycles(graph, component, limit=200):
    """Elementary cycles inside one strongly connected component, each from its smallest module."""
    cycles = []
    for start in sorted(component):
        allowed = {m for m in component if m >= start}
        path, stack = [start], [iter(sorted(t for t in graph[start] if t in allowed))]
        while stack and len(cycles) < limit:
            target = next(stack[-1], None)
            if target is None:
                stack.pop()
                path.pop()
            elif target == start:
                cycles.append(path + [start])
            elif target not in path:
                path.append(target)
                stack.append(iter(sorted(t for t in graph[target] if t in allowed)))
    return cycles


def test_no_import_cycles():
    graph, modules = _edges(), _modules()
    lines = []
    for component in _strong_components(graph):
        for cycle in _cycles(graph, component):
            sites = "; ".join(graph[a][b].where(modules) for a, b in zip(cycle, cycle[1:]))
            lines.append(f"{' -> '.join(cycle)}   [{sites}]")
    assert not lines, f"{len(lines)} import circle(s):\n" + "\n".join(lines)


def _rule_breaks(imp):
    """Why an import breaks the dependency rule (None if it keeps to it)."""
    engine = _engine(imp.source)
    if engine not in ENGINES:
        return None
    if imp.project:
        other = _engine(imp.target)
        if other == engine:
            return None
        if other == APP:
            return "an engine imports the application layer"
        if engine == "continuum":
            return "continuum imports nothing of the project"
        if engine == "inverse" and other != "continuum":
            return "inverse imports only continuum"
        if engine == "particles" and imp.target not in PARTICLES_MAY_IMPORT:
            return f"particles imports only {', '.join(PARTICLES_MAY_IMPORT)}"
        return None
    if engine == "continuum" and imp.target in ("torch", "numba"):
        return "continuum never imports torch or numba"
    if engine == "particles" and imp.target == "torch" and not _torch_backend(imp.source):
        return "particles imports torch only in its torch backend modules"
    return None


def _torch_backend(module):
    return any(part.startswith("torch") for part in module.split(".")[1:])


def test_engines_keep_the_dependency_rule():
    modules = _modules()
    lines = [
        f"{imp.source} imports {imp.target}: {why}   [{imp.where(modules)}]"
        for imp in _imports()
        if (why := _rule_breaks(imp))
    ]
    assert not lines, f"{len(lines)} import(s) against the dependency rule:\n" + "\n".join(lines)


def _loaded_by_import(package):
    """Modules that ``import package`` loads (module-level imports, parent packages included)."""
    by_source = {}
    for imp in _imports():
        if imp.project and imp.module_level:
            by_source.setdefault(imp.source, []).append(imp.target)
    seen, todo = set(), [package]
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        parents = [module.rsplit(".", n)[0] for n in range(1, module.count(".") + 1)]
        todo.extend(by_source.get(module, []) + parents)
    return seen


def test_import_particles_loads_no_torch():
    loaded, modules = _loaded_by_import("particles"), _modules()
    lines = [f"`import particles` loads the torch backend module {m}" for m in sorted(loaded) if _torch_backend(m)]
    lines += [
        f"`import particles` loads {imp.source}, which imports torch at module level   [{imp.where(modules)}]"
        for imp in _imports()
        if imp.source in loaded and imp.target == "torch" and imp.module_level
    ]
    assert not lines, "\n".join(lines)


def _docstring_reason(node):
    doc = ast.get_docstring(node) or ""
    head, marker, reason = doc.partition(LONG_MARKER)
    return bool(marker) and len(reason.split()) >= 3


def _functions(tree, prefix=""):
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield f"{prefix}{node.name}", node
            yield from _functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def test_no_long_functions_without_a_reason():
    lines = []
    for name, tree in _trees().items():
        if _engine(name) not in ENGINES:
            continue
        for qualname, node in _functions(tree):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_LINES and not _docstring_reason(node):
                path = _modules()[name].relative_to(ROOT)
                lines.append(f"{path}:{node.lineno} {qualname}: {length} lines")
    assert not lines, (
        f"{len(lines)} function(s) over {MAX_LINES} lines without '{LONG_MARKER} <reason>' in the docstring:\n"
        + "\n".join(lines)
    )


def _rule_paragraph():
    text = (ROOT / "README.md").read_text()
    start = text.index("The engines do not import each other")
    return text[start : text.index("\n\n", start)]


def test_readme_states_the_same_rule():
    paragraph = _rule_paragraph()
    named = set(re.findall(r"continuum\.[a-z_0-9]+", paragraph))
    assert named == set(PARTICLES_MAY_IMPORT), (
        f"README names {sorted(named)} as what particles may import; the test allows {sorted(PARTICLES_MAY_IMPORT)}"
    )
    for phrase in ("inverse -> continuum", "torch", "numba", LONG_MARKER, f"{MAX_LINES} lines"):
        assert phrase in paragraph, f"README's rule paragraph does not say {phrase!r}"


def test_the_checks_see_what_they_check():
    """The scan itself: relative, in-function and importlib imports, and the circle search."""
    statement = lambda code: ast.parse(code).body[0]  # noqa: E731
    assert {"particles", "continuum.profiles", "continuum.files", "inverse", "suspflow"} <= set(_modules())
    assert _targets("continuum.profiles", statement("from .files import atomic_path")) == ["continuum.files"]
    assert _targets("continuum.profiles", statement("from . import files, h5format")) == [
        "continuum.files",
        "continuum.h5format",
    ]
    assert _targets("continuum", statement("from .files import atomic_path")) == ["continuum.files"]
    assert _targets("continuum.profiles", statement("importlib.import_module('continuum.files')").value) == [
        "continuum.files"
    ]
    found = []
    _walk("continuum.profiles", ast.parse("import torch\ndef f():\n    from .files import atomic_path\n"), False, found)
    assert [(i.target, i.module_level, i.project) for i in found] == [
        ("torch", True, False),
        ("continuum.files", False, True),
    ]
    assert _rule_breaks(found[0]) == "continuum never imports torch or numba"
    graph = {"a": {"b"}, "b": {"c", "a"}, "c": {"a"}, "d": {"a"}}
    (component,) = _strong_components(graph)
    assert component == {"a", "b", "c"}
    assert sorted(_cycles(graph, component)) == [["a", "b", "a"], ["a", "b", "c", "a"]]


def test_the_graph_of_the_tree_holds_the_imports_inside_functions():
    """Imports inside functions are edges of the real graph (they hid the circles of issue 31)."""
    graph = _edges()
    assert "suspflow.particle_config" in graph["suspflow.ensemble"]      # inside _prepare_reseeded
    assert not graph["suspflow.ensemble"]["suspflow.particle_config"].module_level
    assert "suspflow.stages._inputs" in graph["suspflow.commands._common"]
    assert "particles.fcm.mobility" in graph["particles"]
