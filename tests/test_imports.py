"""Every module of tangentbake imports on its own, in a fresh interpreter, and no two modules
import each other (not even through an import inside a function).

Importing a module alone catches what the suite's import order hides: a module that works only
because another one was imported first, or a cycle that breaks depending on which side is
imported first. The static check catches the cycles import time cannot see: two modules that
import each other inside functions load fine in either order and still tie two concerns
together.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "tangentbake"
# Runs the command line when imported (python -m tangentbake); cli.py is imported instead.
NOT_IMPORTABLE = {"tangentbake.__main__"}

# One interpreter per module would take half a minute; a parent that has imported nothing of
# tangentbake forks one child per module instead (one per core at a time), and each child starts
# from that clean state. The parent imports numpy first, which nearly every module needs: it is
# not ours, so sharing it hides no import-order bug of tangentbake's, and it cuts the test from
# about 24 s to 6 s.
_DRIVER = r"""
import importlib, json, os, subprocess, sys, traceback

import numpy  # noqa: F401

assert not [name for name in sys.modules if name.split(".")[0] == "tangentbake"]

failures = {}
names = sys.argv[1:]
if hasattr(os, "fork"):
    running = {}  # pid -> (module, read end of its pipe)

    def reap():
        pid, status = os.wait()
        name, read = running.pop(pid)
        with os.fdopen(read, "rb") as pipe:
            message = pipe.read().decode()
        if status != 0:
            failures[name] = message or f"exit status {status}"

    for name in names:
        if len(running) >= (os.cpu_count() or 1):
            reap()
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(read)
            code = 0
            try:
                importlib.import_module(name)
            except BaseException:
                os.write(write, traceback.format_exc()[-8000:].encode())  # fits the pipe's buffer
                code = 1
            os._exit(code)
        os.close(write)
        running[pid] = (name, read)
    while running:
        reap()
else:
    for name in names:
        result = subprocess.run([sys.executable, "-c", f"import {name}"], capture_output=True, text=True)
        if result.returncode != 0:
            failures[name] = result.stderr
print(json.dumps(failures))
"""


def _modules() -> dict[str, Path]:
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


def test_every_module_imports_alone_in_a_fresh_interpreter():
    names = [name for name in _modules() if name not in NOT_IMPORTABLE]
    assert "tangentbake.preview.shading" in names and "tangentbake.tangents.mikktspace" in names
    result = subprocess.run([sys.executable, "-c", _DRIVER, *names], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    failures = json.loads(result.stdout.strip().splitlines()[-1])
    assert failures == {}, "\n\n".join(f"{name}:\n{message}" for name, message in failures.items())


def test_the_driver_reports_a_module_that_fails_to_import():
    names = ["tangentbake.errors", "tangentbake.no_such_module"]
    result = subprocess.run([sys.executable, "-c", _DRIVER, *names], capture_output=True, text=True, timeout=120)
    failures = json.loads(result.stdout.strip().splitlines()[-1])
    assert list(failures) == ["tangentbake.no_such_module"]
    assert "ModuleNotFoundError: No module named 'tangentbake.no_such_module'" in failures["tangentbake.no_such_module"]


def _imported(module: str, path: Path, modules: dict) -> set[str]:
    """The tangentbake modules ``module`` imports anywhere in its text (top level or inside a
    function): ``from . import x`` names the submodule x when there is one, else the package."""
    package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name in modules)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
            else:
                base = []
            prefix = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                candidate = f"{prefix}.{alias.name}"
                found.add(candidate if candidate in modules else prefix)
    found.discard(module)
    return found & set(modules)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (iterative Tarjan)."""
    index, low, on_stack, stack, cycles = {}, {}, set(), [], []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    cycles.append(sorted(component))
    return cycles


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import():
    # the shape of the device <-> shading cycle this test was written for
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_one_that_imports_it_back():
    modules = _modules()
    graph = {name: _imported(name, path, modules) for name, path in modules.items()}
    assert "tangentbake.preview.device" in graph["tangentbake.preview.shading"]
    assert _cycles(graph) == []


# The command-line layer, and the modules that print a command's output for it.
CLI_LAYER = {"tangentbake.cli", "tangentbake.cli_options", "tangentbake.__main__", "tangentbake.report.output"}


def test_library_code_never_imports_the_command_line_layer():
    modules = _modules()
    cli = {name for name in modules if name in CLI_LAYER or name.endswith(".command")}
    offenders = {
        name: sorted(_imported(name, path, modules) & cli)
        for name, path in modules.items()
        if name not in cli and _imported(name, path, modules) & cli
    }
    assert offenders == {}
