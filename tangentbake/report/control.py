"""Finding control: which finding codes a report keeps, at which severity, and how many per file.

The same rules serve ``validate`` and ``batch --validate``, from the command line and from the
``[validate]`` table of a configuration file (``tangentbake.toml``, or ``[tool.tangentbake]``
of a ``pyproject.toml``, found as :func:`find_config` says)::

    [validate]
    select = ["NORMALMAP", "TANGENT"]          # code prefixes kept (default: every code)
    ignore = ["NORMALMAP_NPOT", "UV_"]         # code prefixes dropped
    severity = { NORMALMAP_NOT_UNIT = "error", UV_STRETCH = "info" }
    max_findings = 50                          # per file, the most severe first
    strict = true                              # warnings fail the run (exit 1)
    green = "opengl"                           # the maps' green convention (was: convention)
    thresholds = { padding_px = 8 }

    [validate.per_path_ignores]                # glob = [code prefixes]
    "legacy/**" = ["NORMALMAP_GREEN"]

Codes are matched by prefix, as ruff matches rule codes: ``NORMALMAP_GREEN`` names every code
that starts with it. When both a selected and an ignored prefix match a code, the longer
(more specific) one decides, and an ignored prefix wins a tie; with no ``select``, every code
not ignored is kept. Severity overrides take the longest matching prefix too. A prefix that
matches no code is an error (a typo would silently do nothing).

Everything here works on the validate stage's :class:`~tangentbake.validate.findings.Finding`
and plain dicts, so a batch worker can apply a control it received as a dict.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from ..errors import OptionsError

CONFIG_NAME = "tangentbake.toml"
PYPROJECT = "pyproject.toml"
SEVERITIES = ("error", "warning", "info")

# [validate] keys and their expected Python types (bool before int: True is an int).
VALIDATE_TYPES = {
    "select": (list,),
    "ignore": (list,),
    "per_path_ignores": (dict,),
    "severity": (dict,),
    "max_findings": (int,),
    "strict": (bool,),
    "green": (str,),
    "convention": (str,),  # the former name of green, read with a deprecation warning
    "thresholds": (dict,),
    "include": (list,),
    "exclude": (list,),
}
# The keys that decide which findings are kept and how severe they are (what a batch worker needs).
CONTROL_KEYS = ("select", "ignore", "per_path_ignores", "severity", "max_findings")


def known_codes() -> tuple[str, ...]:
    from ..validate.findings import CODES

    return tuple(sorted(CODES))


def split_codes(values) -> list[str]:
    """``("A,B", "C")`` to ``["A", "B", "C"]``: the command line takes both spellings."""
    out = []
    for value in values or ():
        out.extend(part.strip() for part in str(value).split(",") if part.strip())
    return out


def _check_prefixes(prefixes, what: str) -> tuple[str, ...]:
    codes = known_codes()
    checked = []
    for prefix in prefixes:
        if not isinstance(prefix, str) or not prefix.strip():
            raise OptionsError(f"{what}: {prefix!r} is not a finding code or prefix")
        prefix = prefix.strip().upper()
        if not any(code.startswith(prefix) for code in codes):
            raise OptionsError(f"{what}: {prefix!r} matches no finding code (tangentbake explain --list shows them)")
        checked.append(prefix)
    return tuple(dict.fromkeys(checked))


def _longest(code: str, prefixes) -> int:
    """The length of the longest prefix of ``code`` among ``prefixes`` (-1: none)."""
    return max((len(p) for p in prefixes if code.startswith(p)), default=-1)


@dataclass(frozen=True)
class FindingControl:
    """select / ignore (code prefixes), per-path ignores ((glob, prefixes), ...), severity
    overrides ({prefix: severity}) and the per-file cap (0: no cap).

    ``root``: the folder per-path globs are relative to (the configuration file's folder)."""

    select: tuple[str, ...] = ()
    ignore: tuple[str, ...] = ()
    per_path_ignores: tuple[tuple[str, tuple[str, ...]], ...] = ()
    severity: tuple[tuple[str, str], ...] = ()
    max_findings: int = 0
    root: str | None = None
    _globs: tuple = field(default=(), compare=False, repr=False)

    def __post_init__(self):
        from ..batch.walk import GlobSet

        object.__setattr__(self, "select", _check_prefixes(self.select, "select"))
        object.__setattr__(self, "ignore", _check_prefixes(self.ignore, "ignore"))
        pairs = []
        for glob, prefixes in self.per_path_ignores:
            pairs.append((glob, _check_prefixes(prefixes, f'per_path_ignores."{glob}"')))
        object.__setattr__(self, "per_path_ignores", tuple(pairs))
        object.__setattr__(self, "_globs", tuple(GlobSet([glob], what="per_path_ignores glob") for glob, _ in pairs))
        overrides = []
        for prefix, level in self.severity:
            (checked,) = _check_prefixes([prefix], "severity")
            if level not in SEVERITIES:
                raise OptionsError(f"severity {prefix}: {level!r} is not a severity (choose error, warning or info)")
            overrides.append((checked, level))
        object.__setattr__(self, "severity", tuple(overrides))
        if isinstance(self.max_findings, bool) or not isinstance(self.max_findings, int) or self.max_findings < 0:
            raise OptionsError(f"max_findings must be a whole number >= 0 (0: no cap), got {self.max_findings!r}")

    @property
    def empty(self) -> bool:
        return not (self.select or self.ignore or self.per_path_ignores or self.severity or self.max_findings)

    # --- building -------------------------------------------------------------------------------

    @classmethod
    def from_table(cls, table: dict, root=None) -> "FindingControl":
        """From a checked [validate] table (only the control keys are read)."""
        return cls(
            select=tuple(table.get("select", ())),
            ignore=tuple(table.get("ignore", ())),
            per_path_ignores=tuple((glob, tuple(codes)) for glob, codes in table.get("per_path_ignores", {}).items()),
            severity=tuple(table.get("severity", {}).items()),
            max_findings=table.get("max_findings", 0),
            root=None if root is None else os.fspath(root),
        )

    def merged(self, *, select=None, ignore=(), severity=(), max_findings=None) -> "FindingControl":
        """The command line over the file: ``select`` (when given) replaces the file's, ``ignore``
        and ``severity`` add to it (a later severity for the same prefix wins), ``max_findings``
        replaces it."""
        levels = dict(self.severity)
        levels.update(dict(severity))
        return FindingControl(
            select=tuple(select) if select else self.select,
            ignore=self.ignore + tuple(ignore),
            per_path_ignores=self.per_path_ignores,
            severity=tuple(levels.items()),
            max_findings=self.max_findings if max_findings is None else max_findings,
            root=self.root,
        )

    def as_dict(self) -> dict:
        """Plain JSON (for a batch task and the manifest's options hash); ``from_dict`` reads it."""
        return {
            "select": list(self.select),
            "ignore": list(self.ignore),
            "per_path_ignores": {glob: list(codes) for glob, codes in self.per_path_ignores},
            "severity": dict(self.severity),
            "max_findings": self.max_findings,
        }

    @classmethod
    def from_dict(cls, data: dict | None) -> "FindingControl":
        return cls() if not data else cls.from_table(data)

    # --- applying -------------------------------------------------------------------------------

    def keeps(self, code: str, paths=()) -> bool:
        """Whether a finding with ``code`` at any of ``paths`` (relative POSIX paths) is reported."""
        ignored = _longest(code, self.ignore)
        for globs, (_, prefixes) in zip(self._globs, self.per_path_ignores):
            if any(globs.match(p) for p in paths):
                ignored = max(ignored, _longest(code, prefixes))
        selected = _longest(code, self.select) if self.select else 0
        return selected > ignored if ignored >= 0 else selected >= 0

    def severity_of(self, code: str, default: str) -> str:
        best, level = -1, default
        for prefix, override in self.severity:
            if code.startswith(prefix) and len(prefix) > best:
                best, level = len(prefix), override
        return level

    def candidate_paths(self, path, base=None) -> list[str]:
        """The relative POSIX spellings of ``path`` per-path globs are matched against: relative
        to the configuration's folder, to ``base`` (the folder walked), and as given."""
        out = []
        given = Path(path)
        for folder in (self.root, base):
            if folder is None:
                continue
            try:
                out.append(given.resolve().relative_to(Path(folder).resolve()).as_posix())
            except (ValueError, OSError):
                pass
        if not given.is_absolute():
            out.append(PurePosixPath(*given.parts).as_posix())
        return list(dict.fromkeys(out))

    def apply(self, findings, paths=()) -> tuple[list, dict]:
        """(kept findings, omitted counts by severity): ignored codes dropped, severities
        overridden, then at most ``max_findings`` kept, the most severe first (in their order)."""
        from ..validate.findings import Finding

        kept = []
        for f in findings:
            if not self.keeps(f.code, paths):
                continue
            level = self.severity_of(f.code, f.severity)
            kept.append(f if level == f.severity else Finding(f.code, level, f.message, dict(f.location)))
        omitted = {s: 0 for s in SEVERITIES}
        if self.max_findings and len(kept) > self.max_findings:
            rank = {s: i for i, s in enumerate(SEVERITIES)}
            order = sorted(range(len(kept)), key=lambda i: (rank[kept[i].severity], i))
            chosen = set(order[: self.max_findings])
            for i in order[self.max_findings :]:
                omitted[kept[i].severity] += 1
            kept = [f for i, f in enumerate(kept) if i in chosen]
        return kept, omitted


# --- configuration files ----------------------------------------------------------------------


def find_config(start=None) -> Path | None:
    """The configuration a run reads when none is named: in the current folder (``start``) and
    then each folder above it, the first ``tangentbake.toml``, or ``pyproject.toml`` holding a
    ``[tool.tangentbake]`` table (a pyproject.toml without one is passed over, as ruff and
    pytest do); None when there is none up to the file system's root."""
    folder = Path(start if start is not None else os.getcwd()).resolve()
    for candidate in (folder, *folder.parents):
        own = candidate / CONFIG_NAME
        if own.is_file():
            return own
        pyproject = candidate / PYPROJECT
        if pyproject.is_file() and _has_tool_table(pyproject):
            return pyproject
    return None


def _has_tool_table(path: Path) -> bool:
    try:
        return isinstance(read_toml(path).get("tool", {}).get("tangentbake"), dict)
    except OptionsError:
        return True  # a broken pyproject.toml that may mean to configure us: read it and say why


def read_toml(path: Path) -> dict:
    # Imported here: a run without a configuration file (batch's no-change re-run) never parses TOML.
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the same parser, as a package
        import tomli as tomllib
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise OptionsError(f"{path}: configuration file not found") from None
    except IsADirectoryError:
        raise OptionsError(f"{path}: configuration file is a folder") from None
    except OSError as error:
        raise OptionsError(f"{path}: cannot read the configuration ({error.strerror or error})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise OptionsError(f"{path}: invalid TOML ({error})") from None


def load_tree(path) -> dict:
    """The tangentbake tables of a configuration file: the whole of a ``tangentbake.toml`` (or
    any other name), the ``[tool.tangentbake]`` table of a ``pyproject.toml``."""
    path = Path(path)
    tree = read_toml(path)
    if path.name == PYPROJECT:
        table = tree.get("tool", {}).get("tangentbake")
        if table is None:
            raise OptionsError(f"{path}: no [tool.tangentbake] table")
        if not isinstance(table, dict):
            raise OptionsError(f"{path}: [tool.tangentbake] must be a table")
        return table
    return tree


def check_validate_table(path, table) -> dict:
    """The [validate] table, every key and value checked (OptionsError naming file and key)."""
    if not isinstance(table, dict):
        raise OptionsError(f"{path}: [validate] must be a table")
    if "convention" in table:
        if "green" in table:
            raise OptionsError(f"{path}: 'validate.convention' is the former name of 'validate.green'; give one of them")
        from ..errors import warn

        warn(f"{path}: 'validate.convention' is deprecated; use 'validate.green'")
        table = {("green" if key == "convention" else key): value for key, value in table.items()}
    for key, value in table.items():
        if key not in VALIDATE_TYPES:
            raise OptionsError(f"{path}: unknown key 'validate.{key}' (known: {', '.join(sorted(VALIDATE_TYPES))})")
        wanted = VALIDATE_TYPES[key]
        if (isinstance(value, bool) and bool not in wanted) or not isinstance(value, wanted):
            raise OptionsError(f"{path}: 'validate.{key}' must be {' or '.join(t.__name__ for t in wanted)}, got {value!r}")
    for key in ("select", "ignore", "include", "exclude"):
        if not all(isinstance(v, str) for v in table.get(key, [])):
            what = "glob strings" if key in ("include", "exclude") else "code prefixes"
            raise OptionsError(f"{path}: 'validate.{key}' must be a list of {what}")
    for glob, codes in table.get("per_path_ignores", {}).items():
        if not isinstance(codes, list) or not all(isinstance(v, str) for v in codes):
            raise OptionsError(f"{path}: 'validate.per_path_ignores.\"{glob}\"' must be a list of code prefixes")
    for prefix, level in table.get("severity", {}).items():
        if not isinstance(level, str):
            raise OptionsError(f"{path}: 'validate.severity.{prefix}' must be error, warning or info, got {level!r}")
    try:
        FindingControl.from_table(table, root=Path(path).parent)
        from ..batch.walk import GlobSet

        for key in ("include", "exclude"):
            GlobSet(table.get(key, []), what=f"validate.{key} glob")
        if "thresholds" in table:
            from ..validate.options import Thresholds

            Thresholds().with_values(table["thresholds"])
        if "green" in table:
            from ..validate.options import CONVENTION_CODES, ValidateOptions

            ValidateOptions(convention=CONVENTION_CODES.get(table["green"], table["green"]))
    except OptionsError as error:
        raise OptionsError(f"{path}: [validate]: {error}") from None
    return dict(table)


TABLES = ("batch", "bake", "overrides", "validate")


def check_tables(path, tree: dict) -> None:
    unknown = sorted(set(tree) - set(TABLES))
    if unknown:
        raise OptionsError(f"{path}: unknown table '{unknown[0]}' (known: {', '.join(TABLES)})")


def validate_config(config_path=None, start=None) -> tuple[Path | None, dict]:
    """(the configuration file read, its checked [validate] table): ``config_path`` (which must
    exist) or the one :func:`find_config` finds from ``start``; (None, {}) when there is none."""
    path = Path(config_path) if config_path else find_config(start)
    if path is None:
        return None, {}
    tree = load_tree(path)
    check_tables(path, tree)
    return path, check_validate_table(path, tree.get("validate", {}))
