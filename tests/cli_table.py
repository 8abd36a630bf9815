"""docs/cli.md, generated from the click command objects: the shared vocabulary (every option
name more than one command takes, with its deprecated spellings) and every option of every
command. tests/test_cli_docs.py checks the file is current; tests/tools/make_cli_doc.py writes it.
"""

from __future__ import annotations

import re
from pathlib import Path

import click
from click.core import UNSET

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "cli.md"

INTRO = """\
# Command-line options

<!-- Generated from the click commands by tests/tools/make_cli_doc.py; tests/test_cli_docs.py
checks it is current. Edit the commands' help, then regenerate. -->

One concept has one option name in every command that has it, with the same values; choices are
read case-insensitively (`--green DX`, `--method MikkTSpace`), and a mistyped command or choice is
answered with the closest one ("did you mean mikktspace?"). Older spellings still work: each is a
hidden alias that prints one line, `tangentbake: warning: --compare is deprecated; use --method`,
and then behaves exactly as the new spelling (a repeatable option adds the alias's values to its
own). Every command ends an error the same way: one line, `tangentbake: error: ...`, naming the file
as the command line named it, and exit 2 for a usage or input error.

The default tangent method is `mikktspace` everywhere a method is chosen (bake, batch, bake-map
where LOW has no TANGENT, preview's baking, convert's baking); validate compares supplied tangents
with MikkTSpace unless `--method` names others. See the README for why.
"""


def _commands():
    from tangentbake.cli import main

    names = sorted(main.list_commands(None))
    return main, [(name, main.get_command(None, name)) for name in names]


def _cell(text: str) -> str:
    return re.sub(r"\s+", " ", str(text)).strip().replace("|", "\\|")


def _flags(option: click.Option) -> str:
    names = [*option.opts, *option.secondary_opts]
    return ", ".join(f"`{name}`" for name in names)


def _values(option: click.Option) -> str:
    kind = option.type
    choice = getattr(kind, "choice", None)
    if choice is not None:  # a comma list of choices
        return "`" + "\\|".join(map(str, choice.choices)) + "`, or a comma list"
    if isinstance(kind, click.Choice):
        text = "`" + "\\|".join(map(str, kind.choices)) + "`"
        aliases = getattr(kind, "aliases", None)
        if aliases:
            text += " (also " + ", ".join(f"`{a}`" for a in aliases) + ")"
        return text
    if option.is_flag:
        return "flag"
    if option.metavar:
        return f"`{_cell(option.metavar)}`"
    if isinstance(kind, click.Path):
        return "folder" if not kind.file_okay else "file"
    if isinstance(kind, click.types._NumberRangeBase):
        return kind.name.replace("range", "").strip() or "number"
    return kind.name


def _default(option: click.Option) -> str:
    value = option.default
    if value is UNSET:
        return ""
    if option.is_flag and option.secondary_opts:
        return f"`{option.opts[0] if value else option.secondary_opts[0]}`"
    if value in (None, (), False, "") or callable(value):
        return ""
    if isinstance(value, (tuple, list)):
        value = "x".join(map(str, value))
    return f"`{value}`"


def _visible(command) -> list[click.Option]:
    return [p for p in command.params if isinstance(p, click.Option) and not p.hidden and p.name != "help"]


def _aliases(command) -> dict[str, list[str]]:
    """option's last flag -> its deprecated spellings."""
    return {option.opts[-1]: [flag for flag, _ in getattr(option, "aliases", ())] for option in _visible(command)}


def render() -> str:
    main, commands = _commands()
    out = [INTRO]
    shared: dict[str, dict] = {}
    for name, command in commands:
        aliases = _aliases(command)
        for option in _visible(command):
            key = option.opts[-1]
            entry = shared.setdefault(key, {"commands": [], "deprecated": set(), "values": set()})
            entry["commands"].append(name)
            entry["deprecated"].update(aliases.get(key, ()))
            entry["values"].add(_values(option))
    out.append("## One name per concept\n")
    out.append("Every option more than one command takes.\n")
    out.append("| option | commands | values | deprecated spellings (hidden aliases) |")
    out.append("|---|---|---|---|")
    for key in sorted(shared, key=lambda k: k.lstrip("-")):
        entry = shared[key]
        if len(entry["commands"]) < 2 and not entry["deprecated"]:
            continue
        deprecated = ", ".join(f"`{flag}`" for flag in sorted(entry["deprecated"])) or ""
        out.append(f"| `{key}` | {', '.join(entry['commands'])} | {'; '.join(sorted(entry['values']))} | {deprecated} |")
    out.append("")
    for name, command in commands:
        out.append(f"## `tangentbake {name}`\n")
        out.append(_cell((command.short_help or command.help or "").split("\n\n")[0]) + f" ([{name}.md]({name}.md))\n")
        aliases = _aliases(command)
        out.append("| option | values | default | meaning |")
        out.append("|---|---|---|---|")
        for option in _visible(command):
            help_text = _cell(option.help or "")
            old = aliases.get(option.opts[-1])
            if old:
                help_text += " (was " + ", ".join(f"`{flag}`" for flag in old) + ")"
            out.append(f"| {_flags(option)} | {_values(option)} | {_default(option)} | {help_text} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"
