"""The green convention's names, in one place.

The command line spells a convention ``opengl`` or ``directx`` (``gl`` and ``dx`` read as
aliases, any case: tangentbake/cli_options.py); validate's options, its reports and its
verdicts use the short codes ``gl`` and ``dx``; messages name them in words."""

from __future__ import annotations

OPTION_SPELLINGS = ("opengl", "directx")  # what --green takes, and what bake-map and convert store
CODES = ("gl", "dx")  # validate's options, reports and verdicts
ALIASES = {"gl": "opengl", "dx": "directx"}  # code -> option spelling (also read on the command line)
TO_CODE = {"opengl": "gl", "directx": "dx"}  # option spelling -> code
LABELS = {"gl": "OpenGL (+Y up)", "dx": "DirectX (Y down)"}  # code -> words in a message


def code(name: str) -> str:
    """The short code of either spelling (anything else is returned as given, for the caller to refuse)."""
    return TO_CODE.get(name, name)


def option_spelling(name: str) -> str:
    """The command line's spelling of either spelling (anything else as given)."""
    return ALIASES.get(name, name)
