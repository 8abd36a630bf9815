"""``tangentbake.toml``: batch defaults and per-glob bake overrides, so build scripts stay short.

::

    [batch]                       # defaults for batch's own options
    include = ["**/*.glb", "**/*.obj"]
    exclude = ["**/wip/**"]
    format = "glb"
    jobs = 8
    timeout = 300
    max_memory = "4G"
    max_tasks_per_child = 250
    validate = true

    [bake]                        # defaults for every file
    weight = "angle"
    crease = 60

    [batch.bake_map]              # batch --bake-maps: the pairs' map options and suffixes
    size = 2048
    samples = 4
    high_suffix = "_hi"

    [validate]                    # finding control for --validate and the reports (report/control.py)
    ignore = ["NORMALMAP_NPOT"]
    severity = { NORMALMAP_NOT_UNIT = "error" }

    [overrides]                   # per-glob, applied in file order, later wins
    "characters/**" = { weight = "area" }
    "props/*.obj" = { crease = 30, unwrap = "always" }
    "heroes/**" = { size = 4096 }   # bake-map options too (a pair matches by its LOW's path)

Precedence for a file's bake options, lowest first: the option dataclasses' defaults, [bake],
options given on the command line, then every [overrides] glob that matches the file. Overrides
come last because they are the most specific statement about a file: a build script passing
``--crease 45`` for the whole tree should not undo the one folder that needs 30. For [batch]
keys, a command-line option beats the file.

Every key is checked when the file is read, before any work: an unknown key or a bad value is
an error naming the file and the key, never ignored. The bake-map options (MAP_TYPES) follow the
same precedence: their defaults (BakeMapOptions), [batch.bake_map], the command line, the
overrides matching the pair's LOW. ``merge_options`` applies these rules to
the command line's values (the batch command only parses and calls it).

The same tables may live in ``[tool.tangentbake]`` of a ``pyproject.toml``; without --config
and SRC_DIR/tangentbake.toml, the first tangentbake.toml or such pyproject.toml in the current
folder or above is read (report.control.find_config), as ruff and pytest find theirs.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from ..bake.options import BakeOptions, build_bake_options
from ..bakemap.options import SAMPLES, BakeMapOptions
from ..bakemap.options import parse_size as parse_map_size
from ..errors import OptionsError, TangentbakeError
from .walk import DEFAULT_INCLUDE, GlobSet

CONFIG_NAME = "tangentbake.toml"
_SIZE = re.compile(r"\s*(\d+(?:\.\d+)?)\s*([kmgt]?)(i?b)?\s*", re.IGNORECASE)

# Expected Python types of each key (bool is checked before int: True is an int in Python).
BAKE_TYPES = {
    "method": (str,),
    "weight": (str,),
    "crease": (int, float),
    "unwrap": (str,),
    "overwrite": (bool,),
    "compress": (str,),
    "morph_tangents": (bool,),
    "strict": (bool,),  # refuse a file whose output would carry a validator error (docs/bake.md)
}
BATCH_TYPES = {
    "include": (list,),
    "exclude": (list,),
    "format": (str,),
    "jobs": (int,),
    "timeout": (int, float),
    "max_memory": (str, int),
    "max_tasks_per_child": (int,),
    "validate": (bool,),
}
# [batch] keys of --bake-maps (kept out of BATCH_TYPES, which the command line always fills)
MAP_BATCH_TYPES = {"bake_maps": (bool,), "bake_map": (dict,)}
# The bake-map options batch exposes ([batch.bake_map], the command line and [overrides]).
MAP_TYPES = {
    "size": (int, str),
    "distance": (str, int, float),
    "samples": (int,),
    "space": (str,),
    "green": (str,),
    "depth": (str, int),
    "dilate": (int,),
}
PAIRING_TYPES = {"low_suffix": (str,), "high_suffix": (str,), "cage_suffix": (str,), "map_suffix": (str,)}


@dataclass(frozen=True)
class BatchConfig:
    """A parsed configuration file (or the empty one)."""

    path: Path | None = None
    batch: dict = field(default_factory=dict)
    bake: dict = field(default_factory=dict)
    overrides: tuple = ()  # ((glob, GlobSet, {key: value}), ...)
    bake_maps: bool | None = None  # [batch] bake_maps, None when the file does not say
    bake_map: dict = field(default_factory=dict)  # [batch.bake_map]: map options and suffixes
    validate: dict = field(default_factory=dict)  # [validate]: finding control (report/control.py), checked


def _check(path: Path, table: str, values, types: dict) -> dict:
    if not isinstance(values, dict):
        raise OptionsError(f"{path}: [{table}] must be a table")
    for key, value in values.items():
        if key not in types:
            raise OptionsError(f"{path}: unknown key '{table}.{key}' (known: {', '.join(sorted(types))})")
        wanted = types[key]
        if isinstance(value, bool) and bool not in wanted:
            raise OptionsError(f"{path}: '{table}.{key}' must be {' or '.join(t.__name__ for t in wanted)}, got {value!r}")
        if not isinstance(value, wanted):
            raise OptionsError(f"{path}: '{table}.{key}' must be {' or '.join(t.__name__ for t in wanted)}, got {value!r}")
        if wanted == (list,) and not all(isinstance(item, str) for item in value):
            raise OptionsError(f"{path}: '{table}.{key}' must be a list of glob strings")
    return dict(values)


def _bake_options(path: Path, where: str, flat: dict) -> BakeOptions:
    try:
        return build_bake_options(**flat)
    except TangentbakeError as error:
        raise OptionsError(f"{path}: {where}: {error}") from None


def load_config(path: Path | None) -> BatchConfig:
    """Read and check a configuration file; ``None`` gives the empty configuration."""
    if path is None:
        return BatchConfig()
    from ..report.control import check_tables, check_validate_table, load_tree

    path = Path(path)
    tree = load_tree(path)  # a tangentbake.toml, or [tool.tangentbake] of a pyproject.toml
    check_tables(path, tree)
    validate = check_validate_table(path, tree.get("validate", {}))
    batch_table = tree.get("batch", {})
    maps_table = {}
    if isinstance(batch_table, dict):
        maps_table = {key: batch_table[key] for key in MAP_BATCH_TYPES if key in batch_table}
        batch_table = {key: value for key, value in batch_table.items() if key not in MAP_BATCH_TYPES}
    batch = _check(path, "batch", batch_table, {**BATCH_TYPES, **MAP_BATCH_TYPES})
    _check(path, "batch", maps_table, MAP_BATCH_TYPES)
    bake_map = _check(path, "batch.bake_map", maps_table.get("bake_map", {}), {**MAP_TYPES, **PAIRING_TYPES})
    for key in ("include", "exclude"):
        if key in batch:
            GlobSet(batch[key], what=f"{path}: batch.{key} glob")
    bake = _check(path, "bake", tree.get("bake", {}), BAKE_TYPES)
    overrides_table = tree.get("overrides", {})
    if not isinstance(overrides_table, dict):
        raise OptionsError(f'{path}: [overrides] must be a table of "glob" = {{ option = value }}')
    overrides = []
    for glob, values in overrides_table.items():
        where = f'overrides."{glob}"'
        if not isinstance(values, dict):
            raise OptionsError(f'{path}: {where} must be an inline table such as {{ weight = "area" }}')
        values = _check(path, where, values, {**BAKE_TYPES, **MAP_TYPES})
        overrides.append((glob, GlobSet([glob], what=f"{path}: override glob"), values))
    config = BatchConfig(
        path=path,
        batch=batch,
        bake=bake,
        overrides=tuple(overrides),
        bake_maps=maps_table.get("bake_maps"),
        bake_map=bake_map,
        validate=validate,
    )
    # Check every value range now, so a bad file fails before any work is done.
    base = library_defaults()
    _bake_options(path, "[bake]", {**base, **bake})
    map_base = {**map_defaults(), **_only(bake_map, MAP_TYPES)}
    _map_options(path, "[batch.bake_map]", map_base)
    from .pairs import check_suffixes

    try:
        check_suffixes(_only(bake_map, PAIRING_TYPES))
    except OptionsError as error:
        raise OptionsError(f"{path}: {error}") from None
    for glob, _, values in overrides:
        _bake_options(path, f'overrides."{glob}"', {**base, **bake, **_only(values, BAKE_TYPES)})
        _map_options(path, f'overrides."{glob}"', {**map_base, **_only(values, MAP_TYPES)})
    return config


def _only(values: dict, types: dict) -> dict:
    return {key: value for key, value in values.items() if key in types}


def map_defaults() -> dict:
    """BakeMapOptions' defaults for the options batch exposes, as flat option names."""
    defaults = BakeMapOptions()
    return {
        "size": list(defaults.size),
        "distance": defaults.distance,
        "samples": defaults.samples,
        "space": defaults.space,
        "green": defaults.green,
        "depth": defaults.depth,
        "dilate": defaults.dilate,
    }


def normalize_map_options(flat: dict) -> dict:
    """The flat bake-map options of a pair, typed and checked (OptionsError with the option's
    own message): size as [width, height] (from 2048, '2048' or '2048x1024'), distance as text
    ('2%' or '0.05'), depth None, '8' or '16' (the map is a PNG: the mesh's normalTexture)."""
    unknown = sorted(set(flat) - set(MAP_TYPES))
    if unknown:
        raise OptionsError(f"unknown bake-map option {unknown[0]!r} (known: {', '.join(MAP_TYPES)})")
    size = flat["size"]
    if isinstance(size, (list, tuple)) and len(size) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in size):
        width, height = int(size[0]), int(size[1])
    elif isinstance(size, bool):
        raise OptionsError(f"--size {size!r}: give WIDTHxHEIGHT (2048x1024) or one number for a square map")
    else:
        width, height = parse_map_size(str(size))
    distance = flat["distance"]
    if isinstance(distance, bool):
        raise OptionsError(
            f"--distance {distance!r}: give a positive distance in LOW's units (0.05) or a share of its diagonal (2%)"
        )
    distance = distance if isinstance(distance, str) else repr(float(distance))
    depth = flat["depth"]
    depth = None if depth is None else str(depth)
    if depth == "float":
        raise OptionsError("--depth float: batch writes each map as a PNG (its mesh's normalTexture), which holds 8 or 16 bits")
    samples = flat["samples"]
    samples = (
        int(samples) if isinstance(samples, (int, str)) and not isinstance(samples, bool) and str(samples).isdigit() else samples
    )
    if samples not in SAMPLES:
        raise OptionsError(f"--samples {samples}: choose one of {', '.join(map(str, SAMPLES))} (an s x s grid)")
    out = {
        "size": [width, height],
        "distance": distance,
        "samples": samples,
        "space": flat["space"],
        "green": flat["green"],
        "depth": depth,
        "dilate": flat["dilate"],
    }
    BakeMapOptions(
        size=(width, height),
        distance=distance,
        samples=samples,
        space=out["space"],
        green=out["green"],
        depth=depth,
        dilate=out["dilate"],
    )
    return out


def _map_options(path: Path, where: str, flat: dict) -> dict:
    try:
        return normalize_map_options(flat)
    except TangentbakeError as error:
        raise OptionsError(f"{path}: {where}: {error}") from None


def library_defaults() -> dict:
    """The option dataclasses' defaults, as flat option names."""
    return flat_options(BakeOptions())


class OptionsResolver:
    """Per-file BakeOptions: ``base`` (defaults < [bake] < command line) then matching overrides."""

    def __init__(self, config: BatchConfig, base: dict, map_base: dict | None = None):
        self.config = config
        self.base = dict(base)
        self.map_base = dict(map_base) if map_base is not None else {**map_defaults(), **_only(config.bake_map, MAP_TYPES)}
        self._cache: dict[tuple, BakeOptions] = {}
        self._map_cache: dict[tuple, dict] = {}

    def check(self) -> None:
        """Refuse base options out of range (e.g. ``--crease nan``) with the option's own message.
        The configuration file's values were checked when it was read, so a failure here comes
        from the command line (or the library caller's ``bake``)."""
        unknown = sorted(set(self.base) - set(BAKE_TYPES))
        if unknown:
            raise OptionsError(f"unknown bake option {unknown[0]!r} (known: {', '.join(BAKE_TYPES)})")
        if () not in self._cache:
            try:
                self._cache[()] = build_bake_options(**self.base)
            except TangentbakeError as error:
                raise OptionsError(str(error)) from None

    def check_maps(self) -> None:
        """Refuse base bake-map options out of range (as ``check`` does for the bake options)."""
        if () not in self._map_cache:
            self._map_cache[()] = normalize_map_options(self.map_base)

    def _matched(self, relative: str) -> tuple:
        return tuple(i for i, (_, globs, _) in enumerate(self.config.overrides) if globs.match(relative))

    def map_options_for(self, relative: str) -> dict:
        """The flat, checked bake-map options of the pair whose LOW is ``relative``."""
        matched = tuple(i for i in self._matched(relative) if _only(self.config.overrides[i][2], MAP_TYPES))
        options = self._map_cache.get(matched)
        if options is None:
            flat = dict(self.map_base)
            for i in matched:
                flat.update(_only(self.config.overrides[i][2], MAP_TYPES))
            where = "options" if not matched else f'overrides."{self.config.overrides[matched[-1]][0]}"'
            options = _map_options(self.config.path or Path("command line"), where, flat)
            self._map_cache[matched] = options
        return options

    def options_for(self, relative: str) -> BakeOptions:
        matched = tuple(i for i in self._matched(relative) if _only(self.config.overrides[i][2], BAKE_TYPES))
        options = self._cache.get(matched)
        if options is None:
            flat = dict(self.base)
            for i in matched:
                flat.update(_only(self.config.overrides[i][2], BAKE_TYPES))
            where = "options" if not matched else f'overrides."{self.config.overrides[matched[-1]][0]}"'
            options = _bake_options(self.config.path or Path("command line"), where, flat)
            self._cache[matched] = options
        return options


def flat_options(options: BakeOptions) -> dict:
    """BakeOptions as the flat dict of option names the CLI and the config file use."""
    return {
        "method": options.tangents.method,
        "weight": options.tangents.weight,
        "crease": None if options.ingest.crease is None else float(options.ingest.crease),
        "unwrap": options.ingest.unwrap,
        "overwrite": bool(options.overwrite),
        "compress": options.compress,
        "morph_tangents": bool(options.morph_tangents),
        # only when on: records and the manifest's option fingerprints stay as they were without it
        **({"strict": True} if options.strict else {}),
    }


def parse_size(text) -> int:
    """'512M', '2G', '1.5GiB' or a plain number of bytes; binary multiples (1G = 2**30)."""
    if text is None:
        return 0
    if isinstance(text, int):
        return text
    match = _SIZE.fullmatch(str(text))
    if not match:
        raise OptionsError(f"--max-memory must be a size such as 512M or 4G, got {text!r}")
    number, unit = float(match.group(1)), match.group(2).lower()
    return int(number * (1 << (10 * " kmgt".index(unit or " "))))


def config_file(src_dir, config_path, start=None) -> Path | None:
    """The configuration a run reads: ``--config`` (which must exist), else SRC_DIR/tangentbake.toml
    when there is one, else the first tangentbake.toml, or pyproject.toml with [tool.tangentbake],
    in the current folder (``start``) or above, else None."""
    if config_path:
        return Path(config_path)
    found = Path(src_dir) / CONFIG_NAME
    if found.is_file():
        return found
    from ..report.control import find_config

    return find_config(start)


@dataclass(frozen=True)
class MergedOptions:
    """What a batch run is given once the command line and the configuration file are merged.

    config : the parsed file (its [overrides] still apply per file, OptionsResolver)
    batch : every [batch] key (BATCH_TYPES), typed: the command line's value where it was given,
        else the file's, else the command line's default; ``include`` empty means every format
        ingest reads, ``max_memory`` is in bytes, ``jobs`` 0 means one per CPU
    bake : the flat bake options every file starts from: defaults < [bake] < the command line
    bake_maps : --bake-maps (the command line's flag, else [batch] bake_maps, else off)
    maps : the flat bake-map options (MAP_TYPES) every pair starts from: BakeMapOptions'
        defaults < [batch.bake_map] < the command line
    """

    config: BatchConfig
    batch: dict
    bake: dict
    bake_maps: bool = False
    maps: dict = field(default_factory=dict)


def merge_options(cli: dict, given: Iterable[str], path: Path | None) -> MergedOptions:
    """Merge the command line's values with the configuration file at ``path`` (None: none).

    cli : every [batch] key (BATCH_TYPES) and every bake option (the names build_bake_options
        takes) with the command line's value, a default where the option was not given
    given : the keys of ``cli`` given on the command line (they beat the file)
    Raises OptionsError for a bad file or value (naming the file and the key).
    """
    given = set(given)
    missing = sorted(set(BATCH_TYPES) - set(cli))
    if missing:
        raise ValueError(f"merge_options: no command-line value for {', '.join(missing)}")
    config = load_config(path)
    batch = {key: cli[key] if key in given or key not in config.batch else config.batch[key] for key in BATCH_TYPES}
    batch["include"] = tuple(batch["include"]) or DEFAULT_INCLUDE
    batch["exclude"] = tuple(batch["exclude"])
    batch["jobs"] = int(batch["jobs"])
    batch["max_memory"] = parse_size(batch["max_memory"])
    batch["max_tasks_per_child"] = int(batch["max_tasks_per_child"])
    batch["validate"] = bool(batch["validate"])
    own = set(BATCH_TYPES) | set(MAP_TYPES) | {"bake_maps"}
    bake = {**library_defaults(), **config.bake, **{key: cli[key] for key in cli if key in given and key not in own}}
    maps = {
        **map_defaults(),
        **_only(config.bake_map, MAP_TYPES),
        **{key: cli[key] for key in MAP_TYPES if key in cli and key in given},
    }
    if "bake_maps" in cli and ("bake_maps" in given or config.bake_maps is None):
        bake_maps = bool(cli["bake_maps"])
    else:
        bake_maps = bool(config.bake_maps)
    return MergedOptions(config=config, batch=batch, bake=bake, bake_maps=bake_maps, maps=maps)
