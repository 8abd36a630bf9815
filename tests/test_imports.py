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
import os
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "tangentbake"
FIXTURES = PACKAGE.parent / "fixtures"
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


# --- what each command imports ------------------------------------------------------------------
#
# Every command runs in a fresh interpreter on a small input, in a folder with no configuration
# file above it, and the modules loaded by the time it exits (its run included, not only its
# import) must not include any the command has no use for. Each of these cost start-up that a
# build script calling the tool thousands of times pays every time (docs/benchmarks.md,
# "Start-up"); each name below says why the command does not need it.

# Pulled in by xml.sax.saxutils (urllib.request, http.client, email, ssl) or importlib.resources
# (zipfile, the resource readers): only the JUnit/Checkstyle reports escape XML and only a
# report's JSON Schema is read from the package; no command below writes or reads either.
_REPORT_ONLY = ("xml.sax", "urllib.request", "http.client", "email", "ssl")
# Only a configuration file is TOML, and the commands run where there is none.
_NO_CONFIG = ("tomllib",)

_RUN_COMMAND = r"""
import atexit, json, runpy, sys

listing = sys.argv[1]

def _dump():
    with open(listing, "w") as handle:
        json.dump(sorted(sys.modules), handle)

atexit.register(_dump)
exec(sys.argv[2])
sys.argv = ["tangentbake", *sys.argv[3:]]
runpy.run_module("tangentbake", run_name="__main__")
"""


def _command(tmp_path, *args, prelude: str = "") -> tuple[set[str], str]:
    """The modules loaded when ``tangentbake ARGS`` exits, after checking that it succeeded,
    and its stdout (``prelude``: Python run first, in the same process)."""
    listing = tmp_path / "modules.json"
    result = subprocess.run(
        [sys.executable, "-c", _RUN_COMMAND, str(listing), prelude, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    return set(json.loads(listing.read_text())), result.stdout


def _loaded_by(tmp_path, *args) -> set[str]:
    return _command(tmp_path, *args)[0]


def _present(modules: set[str], forbidden) -> list[str]:
    """The forbidden names loaded, as a module or as any submodule of one."""
    return sorted(name for name in forbidden if any(m == name or m.startswith(name + ".") for m in modules))


def test_the_module_check_sees_what_a_command_imports(tmp_path):
    # the check itself: --version loads click and tangentbake.cli, and a forbidden name matches
    # its submodules (xml matches xml.sax.saxutils)
    modules = _loaded_by(tmp_path, "--version")
    assert {"click", "tangentbake.cli"} <= modules
    assert _present({"xml.sax.saxutils", "numpy"}, ["xml", "numpy.ma", "numpy"]) == ["numpy", "xml"]


def test_help_imports_no_numpy_and_nothing_a_command_would_need(tmp_path):
    # --help imports every command's module for its line and nothing a command runs with
    heavy = ("numpy", "scipy", "trimesh", "OpenImageIO", "concurrent.futures", "hashlib", "logging", "importlib.resources")
    # difflib: only a mistyped command or option is matched against the known ones
    assert _present(_loaded_by(tmp_path, "--help"), heavy + _REPORT_ONLY + _NO_CONFIG + ("difflib",)) == []


def test_bake_of_a_gltf_imports_only_what_the_bake_uses(tmp_path):
    from tangentbake import kernels

    modules = _loaded_by(tmp_path, "bake", FIXTURES / "Cube" / "Cube.gltf", "-o", tmp_path / "out.glb")
    assert {"numpy", "tangentbake.bake.run", "tangentbake.gltf.writer"} <= modules
    unused = (
        "trimesh",  # glTF goes through the package's own reader
        "OpenImageIO",  # no image is decoded: Cube's textures are copied as bytes
        "numpy.ma",  # nothing masked (numpy's unique() imports it when asked for the values alone)
        "hashlib",  # nothing is hashed (only batch's manifest and GitLab's fingerprints hash)
        "logging",  # only trimesh's loggers are silenced, and only around trimesh
        "fractions",  # fpmath's constants are integer quotients, each rounded once
        "decimal",
        "importlib.resources",  # the summary is printed, not checked against its schema
    )
    # scipy is the numpy twin's union-find; with the compiled kernels it is never needed
    unused += ("scipy",) if kernels.available() else ()
    assert _present(modules, unused + _REPORT_ONLY + _NO_CONFIG) == []


def test_a_batch_with_nothing_to_do_imports_no_numpy(tmp_path):
    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    (src / "bunny.glb").write_bytes((FIXTURES / "BakeMap" / "bunny_low.glb").read_bytes())
    # The bake, which records the input's status as settled at once (the file is seconds old,
    # younger than the settling margin), so that the next run has nothing to read or redo.
    _command(tmp_path, "batch", src, "-o", out, "-q", prelude="import tangentbake.batch.hashing as h; h.RACY_NS = 0")
    modules, records = _command(tmp_path, "batch", src, "-o", out)
    summary = json.loads(records.splitlines()[-1])
    assert (summary["tasks"], summary["skipped"]) == (0, 1)  # nothing was read or redone
    assert {"tangentbake.batch.runner", "tangentbake.batch.manifest"} <= modules
    unused = (
        "numpy",  # no file is baked: the decision is one stat per input and output
        "hashlib",  # the manifest's keys are blake2b from _blake2, without OpenSSL's _hashlib
        "tempfile",  # nothing is staged
        "shutil",
        "importlib.resources",  # the records are written, not checked against their schema
    )
    assert _present(modules, unused + _REPORT_ONLY + _NO_CONFIG) == []


def test_validate_and_bake_map_import_no_report_or_mesh_library_they_do_not_use(tmp_path):
    common = _REPORT_ONLY + _NO_CONFIG + ("trimesh", "hashlib")  # PNG and GLB inputs; nothing hashed
    # importlib.resources: a report's JSON Schema is read only when a report is checked against it
    common += ("importlib.resources",)
    validated = _loaded_by(tmp_path, "validate", "-q", FIXTURES / "Avocado" / "Avocado_normal.png")
    assert {"OpenImageIO", "tangentbake.validate.run"} <= validated
    assert _present(validated, common) == []
    low = FIXTURES / "BakeMap" / "bunny_low.glb"
    baked = _loaded_by(tmp_path, "bake-map", low, "--high", low, "-o", tmp_path / "map.png", "--size", "32")
    assert "tangentbake.bakemap.run" in baked
    # a PNG map is written by io/png.py: no image library for a mesh in and a PNG out; numpy.ma,
    # which numpy's unique() of values alone imports: the margin's dilation walks a mask instead
    assert _present(baked, common + ("OpenImageIO", "numpy.ma")) == []


def test_the_command_line_runs_numpy_with_one_blas_thread_unless_told_otherwise(tmp_path):
    # OpenBLAS starts its pool when numpy is imported, and no stage gives it work (cli.py)
    code = (
        "import os, sys\n"
        "from tangentbake.cli import main\n"
        "try:\n"
        "    main(['--version'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'))\n"
    )
    environment = {key: value for key, value in os.environ.items() if key != "OPENBLAS_NUM_THREADS"}
    for given, expected in ((None, "1"), ("3", "3")):
        env = environment if given is None else {**environment, "OPENBLAS_NUM_THREADS": given}
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 0, result.stderr
        assert result.stdout.splitlines()[-1] == expected
