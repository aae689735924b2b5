"""The package's rooms: layers that import one way, no circle, no private name taken across
modules, imports inside functions only with a reason, one import namespace, and the public
names users rely on (the API and the pytest plugin) pinned."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "swarm_emulator"
# lowest first; a module may import its own layer's modules and those of the layers below it.
# A module is in the layer of the longest prefix that names it.
LAYERS = [
    ["netmodel"],
    ["agent"],
    ["supervisor"],
    ["experiments.config"],
    ["experiments.run"],
    ["experiments.studies"],
    ["experiments.cluster"],
    ["experiments.cli", "experiments.api", "experiments.pytest_plugin", "experiments"],
]


def _modules() -> dict[str, Path]:
    """Every module of the installed package (the four top directories), by dotted name."""
    out = {}
    for top in ("netmodel", "agent", "supervisor", "experiments"):
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join([PACKAGE, *parts])] = path
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    name = module.removeprefix(PACKAGE + ".")
    best = max(((len(p), i) for i, layer in enumerate(LAYERS) for p in layer
                if name == p or name.startswith(p + ".")), default=None)
    assert best is not None, f"{module}: in no layer of LAYERS"
    return best[1]


class Imports(ast.NodeVisitor):
    """One module's imports of the package: the modules it imports (each with the line and
    whether the import sits in a function), the private names it takes from them, and the
    names it binds to modules of ours."""

    def __init__(self, module: str, path: Path):
        self.module, self.path = module, path
        self.lines = path.read_text().splitlines()
        self.edges: list[tuple[str, int, bool]] = []
        self.private: list[str] = []
        self.aliases: dict[str, str] = {}
        self.depth = 0
        self.visit(ast.parse(path.read_text()))

    def _function(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = _function

    def visit_Import(self, node):
        for a in node.names:
            if a.name.split(".")[0] == PACKAGE:
                self.edges.append((a.name, node.lineno, self.depth > 0))
                if a.asname:
                    self.aliases[a.asname] = a.name
        self._reasoned(node)

    def visit_ImportFrom(self, node):
        if node.level or not node.module or node.module.split(".")[0] != PACKAGE:
            self._reasoned(node)
            return
        for a in node.names:
            sub = f"{node.module}.{a.name}"
            if sub in MODULES:
                self.edges.append((sub, node.lineno, self.depth > 0))
                self.aliases[a.asname or a.name] = sub
            else:
                self.edges.append((node.module, node.lineno, self.depth > 0))
                if a.name.startswith("_"):
                    self.private.append(f"line {node.lineno}: {a.name} from {node.module}")
        self._reasoned(node)

    def visit_Attribute(self, node):
        if isinstance(node.value, ast.Name) and node.value.id in self.aliases \
                and node.attr.startswith("_") and not node.attr.startswith("__"):
            self.private.append(f"line {node.lineno}: {node.value.id}.{node.attr}")
        self.generic_visit(node)

    unreasoned: list[int]

    def _reasoned(self, node):
        """An import inside a function needs a comment that says why (start-up time, an
        optional dependency): on its line, or on a comment line above its block of imports."""
        if self.depth == 0:
            return
        self.__dict__.setdefault("unreasoned", [])
        i = node.lineno - 1
        while i >= 0:
            text = self.lines[i].strip()
            if "#" in text:
                return
            if i < node.lineno - 1 and not text.startswith(("import ", "from ")) and text:
                break
            i -= 1
        self.unreasoned.append(node.lineno)


IMPORTS = {m: Imports(m, p) for m, p in MODULES.items()}


def test_every_module_is_in_a_layer():
    for module in MODULES:
        _layer(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_a_module_imports_only_its_own_layer_and_those_below(module):
    mine = _layer(module)
    for imported, line, _ in IMPORTS[module].edges:
        assert imported in MODULES, f"{module} line {line}: {imported} is not a module of the package"
        assert _layer(imported) <= mine, f"{module} line {line} imports {imported}, a layer above it"


def test_no_module_takes_a_private_name_of_another():
    taken = {m: i.private for m, i in IMPORTS.items() if i.private}
    assert taken == {}


def test_imports_inside_functions_say_why():
    unreasoned = {m: i.unreasoned for m, i in IMPORTS.items() if getattr(i, "unreasoned", None)}
    assert unreasoned == {}


def test_the_import_graph_has_no_circle():
    graph = {m: {e for e, _, _ in i.edges if e != m} for m, i in IMPORTS.items()}
    # a package's __init__ runs before its modules: importing a module imports its parents
    for m in MODULES:
        parent = m.rpartition(".")[0]
        if parent in MODULES:
            graph[m].add(parent)
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            assert state.get(n) != 1, "import circle: " + " -> ".join([*path[path.index(n):], n])
            if n not in state:
                visit(n, [*path, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_the_layout_check_finds_what_it_forbids(tmp_path):
    """The checks above can fail: an upward import, a private name and an unexplained import
    in a function, each in a module of their own, are all found."""
    path = tmp_path / "bad.py"
    path.write_text("from swarm_emulator.experiments.run import runner\n"
                    "from swarm_emulator.experiments.studies.sweep import _texts\n"
                    "def f():\n    import swarm_emulator.experiments.cli\n    return runner._why\n")
    bad = Imports(f"{PACKAGE}.experiments.run.bad", path)
    assert [e for e, _, _ in bad.edges] == [f"{PACKAGE}.experiments.run.runner",
                                             f"{PACKAGE}.experiments.studies.sweep",
                                             f"{PACKAGE}.experiments.cli"]
    assert [_layer(e) > _layer(bad.module) for e, _, _ in bad.edges] == [False, True, True]
    assert len(bad.private) == 2 and bad.unreasoned == [4]


def test_only_the_namespace_is_importable_from_outside_the_checkout(tmp_path):
    code = ("import importlib.util as u, swarm_emulator.experiments.cli\n"
            "print([m for m in ('agent', 'supervisor', 'netmodel', 'experiments') if u.find_spec(m)])")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env={"PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


# ---- what users import, name or use as a fixture ------------------------------------------------


def _public(obj) -> set[str]:
    return {n for n in vars(obj) if not n.startswith("_")}


def test_the_api_s_public_names_are_pinned():
    from swarm_emulator.experiments import api

    assert api.__all__ == ["Config", "ConfigError", "Run", "emulate", "load_scenario", "simulate", "sweep"]
    assert all(hasattr(api, n) for n in api.__all__)
    assert _public(api.Run) == {"temporary", "close", "keep", "config", "metrics", "trajectories",
                                "events", "plot", "view"}


def test_the_plugin_s_fixtures_and_handle_are_pinned():
    from _pytest.fixtures import FixtureFunctionDefinition

    from swarm_emulator.experiments import pytest_plugin as plugin

    fixtures = {n for n, v in vars(plugin).items() if isinstance(v, FixtureFunctionDefinition)}
    assert fixtures == {"zenoh_router", "swarm", "no_process_left_behind"}
    assert issubclass(plugin.SwarmError, AssertionError)
    assert _public(plugin.SwarmRun) == {"events", "wait_started", "wait_converged", "wait_lost",
                                        "wait_event", "wait_samples", "pids", "inject", "stop", "result"}
