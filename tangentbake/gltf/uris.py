"""The URI rule of glTF inputs, without numpy (the batch parent hashes dependencies with it).

A (non-data:) URI names a file inside the asset's folder only as a plain relative path: it is
percent-decoded, '\\' is read as '/', dot segments are removed as a URI resolver would, and it is
refused if it then leaves the folder, is absolute, has a scheme or a host, a NUL or another
control character. tangentbake/gltf/document.py adds the real-path check (symlinks) on top.
"""

from __future__ import annotations

import re
import urllib.parse

MAX_URI_IN_MESSAGE = 200
_URI_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
_WINDOWS_DRIVE = re.compile(r"^[A-Za-z]:")


def describe(value) -> str:
    """A JSON value as a message names it: 'a string', 'the number 1.5', 'true', ..."""
    if value is True or value is False:
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, float):
        return f"the number {value!r}"
    if isinstance(value, int):
        text = str(value)
        return f"the integer {text}" if len(text) <= 24 else f"an integer with {len(text)} digits"
    return type(value).__name__


def shown(uri: str) -> str:
    return uri if len(uri) <= MAX_URI_IN_MESSAGE else uri[:MAX_URI_IN_MESSAGE] + "..."


class UriRefused(ValueError):
    """A URI that names no file inside the asset's folder; ``str()`` is the problem."""


def relative_uri_path(uri) -> str:
    """The relative file path a (non-data:) URI names: percent-decoded, '\\' as '/', dot segments
    removed; UriRefused if it is not a plain relative path inside the asset's folder. The one rule
    for every reader of URIs (the glTF reader, and batch's dependency hashing)."""
    if not isinstance(uri, str):
        raise UriRefused(f"URI is {describe(uri)}, not a string")
    if _URI_CONTROL.search(uri):
        raise UriRefused(f"URI '{shown(uri)}' holds control characters")
    try:
        parsed = urllib.parse.urlsplit(uri)
    except ValueError:
        parsed = None
    if parsed is None or parsed.scheme or parsed.netloc:
        raise UriRefused(f"URI '{shown(uri)}' is not a relative path (only data: and relative URIs are allowed)")
    relative = urllib.parse.unquote(parsed.path)
    if "\0" in relative:
        raise UriRefused(f"URI '{shown(uri)}' holds a NUL byte")
    relative = relative.replace("\\", "/")
    outside = UriRefused(f"URI '{shown(uri)}' points outside the asset's folder")
    if not relative or relative.startswith("/") or _WINDOWS_DRIVE.match(relative):
        raise outside
    parts: list[str] = []
    for part in relative.split("/"):
        if part == "..":
            if not parts:
                raise outside
            parts.pop()
        elif part not in ("", "."):
            parts.append(part)
    if not parts:
        raise outside
    return "/".join(parts)
