"""The import contract (tests/tools/import_cycles.py, run by `make lint`): no import cycle among
the modules of sim/minksort, and the checker sees the cycles it should."""

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tests" / "tools" / "import_cycles.py"


def _tool():
    spec = importlib.util.spec_from_file_location("import_cycles", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_package_has_no_import_cycle():
    out = subprocess.run([sys.executable, str(TOOL), str(ROOT / "sim" / "minksort")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert " 0 import cycle(s)" in out.stdout


def _package(tmp_path, files: dict) -> Path:
    root = tmp_path / "pkg"
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_cycles_are_found_with_the_imports_on_them(tmp_path):
    tool = _tool()
    root = _package(tmp_path, {
        "__init__.py": "",
        "a.py": "from .sub import b\n",                      # relative, a module
        "sub/__init__.py": "",
        "sub/b.py": "def f():\n    from ..c import thing\n",  # inside a function: counts
        "c.py": "import pkg.a\nthing = 1\n",                 # absolute
        "d.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import e\n",
        "e.py": "from .d import x\n",                        # d -> e only for type checkers
    })
    mods, edges = tool.graph(root)
    assert set(mods) == {"pkg", "pkg.a", "pkg.sub", "pkg.sub.b", "pkg.c", "pkg.d", "pkg.e"}
    assert tool.strongly_connected(edges) == [["pkg.a", "pkg.c", "pkg.sub.b"]]
    assert tool.shortest_loop(["pkg.a", "pkg.c", "pkg.sub.b"], edges)[0] == "pkg.a"
    out = subprocess.run([sys.executable, str(TOOL), str(root)], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 1
    assert "1 import cycle(s)" in out.stdout
    assert "pkg.sub.b -> pkg.c  (pkg/sub/b.py:2)" in out.stdout


def test_own_packages_are_not_dependencies(tmp_path):
    """A module importing its own package (``from . import x``, ``from .. import y``) is no cycle:
    Python initialises the package before the module runs."""
    tool = _tool()
    root = _package(tmp_path, {
        "__init__.py": "from .sub import m\n",
        "sub/__init__.py": "from . import m\n",
        "sub/m.py": "from .. import VERSION\nfrom . import other\n",
        "sub/other.py": "",
    })
    _, edges = tool.graph(root)
    assert tool.strongly_connected(edges) == []
    assert set(edges["pkg.sub.m"]) == {"pkg.sub.other"}


def _private_imports(package: Path) -> list[str]:
    """``from <a module of the package> import _name`` anywhere in ``package`` (the bindings'
    ``_native`` aside): a private name used across modules should be a public helper."""
    import ast

    found = []
    for path in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            inside = node.level > 0 or (node.module or "").split(".")[0] == package.name
            if not inside or (node.module or "").split(".")[-1] == "_native":
                continue
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__") and alias.name != "_native":
                    found.append(f"{path.relative_to(package.parent)}:{node.lineno}: {alias.name}")
    return found


def test_no_module_imports_another_modules_private_names(tmp_path):
    assert _private_imports(ROOT / "sim" / "minksort") == []
    root = _package(tmp_path, {"__init__.py": "", "a.py": "def _helper(): pass\n",
                               "b.py": "from .a import _helper\nfrom . import _native\n"})
    assert _private_imports(root) == ["pkg/b.py:1: _helper"]


def test_a_module_over_600_lines_says_in_its_docstring_why_it_is_one():
    import ast
    import re

    long = []
    for path in sorted((ROOT / "sim" / "minksort").rglob("*.py")):
        text = path.read_text()
        if text.count("\n") <= 600:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        # the reason follows its length in the docstring: "(~650 lines: ...)" or "(~650 lines): ..."
        if not re.search(r"~\d+ lines\)?:", doc):
            long.append(f"{path.relative_to(ROOT)} ({text.count(chr(10))} lines)")
    assert not long, "modules over ~600 lines without a reason in their docstring: " + ", ".join(long)
