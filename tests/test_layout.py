"""The shape of the code base itself: no import loop in jaxgrasp/, no module over 400 lines, and the library never
importing the clone's `train` shims (the robot side without JAX: tests/test_robot_pc.py)."""

import ast
import pathlib
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = REPO / "jaxgrasp"
MAX_LINES = 400


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the jaxgrasp modules it imports anywhere in its file (module level, inside functions, under
    TYPE_CHECKING): `from a.b import c` is an edge to a.b.c when that is a module, else to a.b."""
    modules = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                         for a in node.names]
            else:
                continue
            for name in names:
                target = resolve(name) if name.split(".")[0] == "jaxgrasp" else None
                if target and target != module:
                    graph[module].add(target)
    return graph


def loops(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph)))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_loop_finder_finds_a_loop():
    assert loops({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert loops({"a": {"b"}, "b": set()}) == []


def test_no_import_loop_in_the_package():
    graph = import_graph()
    assert graph["jaxgrasp.data.pipeline"] >= {"jaxgrasp.data.config", "jaxgrasp.data.transforms"}  # edges seen
    assert loops(graph) == []


def test_no_module_over_400_lines():
    long = {str(p.relative_to(REPO)): n for p in _modules().values()
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def imports_of_train(source: str) -> list[str]:
    """What a module's source takes from the top-level `train` package: import statements anywhere in the
    file, and importlib.import_module / runpy.run_module / __import__ calls with a literal module name."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.append(node.module)
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None)) in ("import_module", "run_module",
                                                                                  "__import__")):
            found.append(node.args[0].value)
    return [name for name in found if name == "train" or name.startswith("train.")]


def test_the_train_import_finder_finds_each_form():
    code = ("import os\nimport train.predict\ndef f():\n    from train.model_args import x\n"
            "    importlib.import_module('train.live')\n    runpy.run_module('train.export')\n"
            "from training import y\nimport jaxgrasp.training\n")
    assert imports_of_train(code) == ["train.predict", "train.model_args", "train.live", "train.export"]


def test_the_library_never_imports_train():
    """An installed wheel has no `train` (pyproject installs jaxgrasp* only): every command lives in
    jaxgrasp/commands, and train/*.py are shims of them."""
    used = {str(p.relative_to(REPO)): names for p in _modules().values() if (names := imports_of_train(p.read_text()))}
    assert used == {}
    tomllib = __import__("pytest").importorskip("tomllib")  # Python 3.11+
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert pyproject["tool"]["setuptools"]["packages"]["find"]["include"] == ["jaxgrasp*"]
    assert pyproject["project"]["scripts"]["jaxgrasp"] == "jaxgrasp.commands:main"


# The robot side without JAX: tests/test_robot_pc.py (every robot module and command, the stack hidden).
