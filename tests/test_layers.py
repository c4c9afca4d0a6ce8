"""The house's layers: the floor (core/) imports nothing of ours, each part imports only the floor
and the parts below it, the application (quadarm/) is imported by nobody, no two files import
each other round a cycle (whether the import is at the top or inside a function), and no module
imports another package's private names.

The imports are read from the source with `ast`, so an import hidden in a function counts."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# the rank of each package: a module may import its own package and packages of a lower rank
LAYERS = {"core": 0, "leg": 1, "gait": 2, "bridge": 2, "sim": 3, "recordings": 3, "quadarm": 4}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in LAYERS:
        for f in sorted((REPO / pkg).rglob("*.py")):
            parts = f.relative_to(REPO).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """(module imported, names taken from it, line) for every import of the file, wherever it is."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [a.name for a in node.names]
            out.append((base, names, node.lineno))
            # `from pkg import module` imports the module too
            out += [(f"{base}.{n}", [], node.lineno) for n in names if f"{base}.{n}" in MODULES]
    return out


def _ours(mod: str) -> str | None:
    """The module of ours an imported name resolves to (the longest known prefix)."""
    parts = mod.split(".")
    for i in range(len(parts), 0, -1):
        cand = ".".join(parts[:i])
        if cand in MODULES:
            return cand
    return None


GRAPH = {name: sorted({(t, line) for imp, _, line in _imports(name, path) if (t := _ours(imp)) and t != name})
         for name, path in MODULES.items()}


def test_every_package_has_a_layer():
    found = {p.name for p in REPO.iterdir() if (p / "__init__.py").exists()}
    assert found == set(LAYERS), f"packages without a layer in this test: {found - set(LAYERS)}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_only_look_down(name):
    own = name.split(".")[0]
    wrong = [f"line {line}: {t}" for t, line in GRAPH[name]
             if t.split(".")[0] != own and LAYERS[t.split(".")[0]] >= LAYERS[own]]
    assert not wrong, f"{name} ({own}, layer {LAYERS[own]}) imports sideways or up: {wrong}"


def test_no_import_cycle():
    seen: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        seen[n] = 1
        path.append(n)
        for t, _ in GRAPH[n]:
            if seen.get(t) == 1:
                return path[path.index(t):] + [t]
            if t not in seen and (cycle := visit(t)):
                return cycle
        path.pop()
        seen[n] = 2
        return None

    for n in sorted(GRAPH):
        if n not in seen and (cycle := visit(n)):
            pytest.fail("import cycle: " + " -> ".join(cycle))


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_private_name_imported_across_packages(name):
    own = name.split(".")[0]
    wrong = [f"line {line}: from {mod} import {n}" for mod, names, line in _imports(name, MODULES[name])
             if (t := _ours(mod)) and t.split(".")[0] != own for n in names if n.startswith("_") and not n.endswith("__")]
    assert not wrong, f"{name} imports private names of another package: {wrong}"


def test_the_checker_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from quadarm.launch import walk\n")
    assert ("quadarm.launch", ["walk"], 2) in _imports("leg.m", f)


# modules that read a TOML file of their own, which is no robot description
OTHER_TOML = {"quadarm.gamepad": "a gamepad mapping (quadarm/gamepad.toml)", "quadarm.hardware": "the boards' serial numbers"}


def test_one_module_reads_the_robot_description():
    """The robot description (and the calibration files beside it) is parsed in one place,
    `core/spec.py`: no other module of the packages, nor the firmware's config generator, calls
    tomllib (but those of `OTHER_TOML`, for files of their own). The others take the
    `core.spec.RobotSpec` it makes."""
    files = dict(MODULES, **{"firmware.gen_config": REPO / "firmware" / "gen_config.py"})
    readers = set()
    for name, path in files.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            calls_it = isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "tomllib"
            imports_it = isinstance(node, ast.ImportFrom) and node.module == "tomllib"
            if calls_it or imports_it:
                readers.add(name)
    others = readers - {"core.spec"} - set(OTHER_TOML)
    assert "core.spec" in readers and not others, f"modules that read TOML themselves: {sorted(others)}"
