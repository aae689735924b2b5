"""The package's layering and its one import namespace."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# each layer may import only the layers below it
BELOW = {"netmodel": set(), "agent": {"netmodel"}, "supervisor": {"netmodel", "agent"}}


def _internal_imports(path: Path) -> list[tuple[str, bool]]:
    """(layer imported, whether the import sits inside a function) for each swarm_emulator import."""
    tree = ast.parse(path.read_text())
    nested = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
              for n in ast.walk(f)}
    out = []
    for node in ast.walk(tree):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module or ""] if isinstance(node, ast.ImportFrom) else []
        for name in names:
            parts = name.split(".")
            if parts[0] == "swarm_emulator" and len(parts) > 1:
                out.append((parts[1], id(node) in nested))
    return out


@pytest.mark.parametrize("layer", sorted(BELOW))
def test_lower_layers_import_only_what_is_below_them(layer):
    for path in sorted((ROOT / layer).glob("*.py")):
        for imported, in_function in _internal_imports(path):
            assert imported == layer or imported in BELOW[layer], f"{path.name} imports {imported}"
            assert not in_function, f"{path.name} hides an import of {imported} in a function"


def test_only_the_namespace_is_importable_from_outside_the_checkout(tmp_path):
    code = ("import importlib.util as u, swarm_emulator.experiments.cli\n"
            "print([m for m in ('agent', 'supervisor', 'netmodel', 'experiments') if u.find_spec(m)])")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env={"PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
