"""Every command has --help with an example, is documented in docs/, and --help stays light."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner
from helpers import ROOT

from tangentbake.cli import main

COMMANDS = sorted(main.list_commands(None))


def test_the_commands_are_the_documented_set():
    assert COMMANDS == ["bake", "bake-map", "batch", "bench", "convert", "explain", "preview", "validate"]


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_an_example_and_a_docs_page(command):
    result = CliRunner().invoke(main, [command, "--help"])
    assert result.exit_code == 0
    assert "Example" in result.stdout and f"tangentbake {command}" in result.stdout
    page = ROOT / "docs" / f"{command}.md"
    assert f"tangentbake {command}" in page.read_text(encoding="utf-8")
    assert f"docs/{command}.md" in (ROOT / "README.md").read_text(encoding="utf-8")


def test_group_help_imports_no_heavy_module():
    # Build scripts call the tool thousands of times; --help and argument errors must not pay
    # for numpy, scipy or the mesh libraries.
    code = (
        "import sys; from tangentbake.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('numpy', 'scipy', 'trimesh', 'OpenImageIO', 'pymeshlab', 'xatlas', 'matplotlib') if m in sys.modules]\n"
        "print('heavy:' + ','.join(heavy))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip().splitlines()[-1] == "heavy:"


def test_the_options_table_in_docs_cli_md_is_current():
    from cli_table import DOC, render

    assert DOC.read_text(encoding="utf-8") == render(), "docs/cli.md is out of date; run `python tests/tools/make_cli_doc.py`"


def test_the_options_table_lists_every_option_of_every_command():
    from cli_table import DOC

    text = DOC.read_text(encoding="utf-8")
    for name in COMMANDS:
        command = main.get_command(None, name)
        section = text.split(f"## `tangentbake {name}`\n", 1)[1].split("\n## ", 1)[0]
        for option in command.params:
            if getattr(option, "hidden", False) or option.param_type_name != "option":
                continue
            assert f"| `{option.opts[0]}`" in section, (name, option.opts)
        # a deprecated spelling is named as what it was, never as an option of its own
        for option in command.params:
            if getattr(option, "hidden", False):
                assert f"| `{option.opts[0]}`" not in section and f"(was `{option.opts[0]}`" in section, (name, option.opts)
