"""The batch runner: plan (walk, shard, fingerprint, decide) → run (local pool or Dask) → record.

The parent process never touches mesh data: it walks, hashes, keeps the manifest, writes the
report and draws progress; every file's work is ``worker.run_task`` in a worker process, the same
function whatever the executor, so local and cluster runs give the same outputs.

Order of effects for one file, chosen so that a kill at any moment is safe:
1. the worker stages the output in a hidden folder and renames it into place (main file last);
2. the parent stats the outputs and appends the manifest entry to the journal;
3. the record goes to stdout / the report.
A kill between 1 and 2 leaves a correct output without an entry (it is redone, identically).
Durability across a power loss: local workers do not fsync each output; the parent flushes the
output file system once (syncfs) before it compacts the manifest. A journal entry whose output
did not reach the disk (a power loss mid-run can leave a renamed file empty) fails the next run's
size check and is redone; the compacted manifest never names an output that is not on disk.
A failed file leaves no output: the worker never renames a failed stage into place, and the
parent removes outputs of an earlier, now stale, success (a file that was fine before and fails
after an edit must not leave the old version looking current).
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..errors import OptionsError, OutputError
from .config import MAP_TYPES, PAIRING_TYPES, BatchConfig, OptionsResolver, _only, flat_options, map_defaults
from .hashing import blake2b
from .manifest import Manifest, other_manifest_outputs, sync_filesystem
from .progress import Progress
from .walk import DEFAULT_INCLUDE, OUTPUT_FORMATS, GlobSet, Presence, output_path, shard_of, walk

# Every batch holds this shared; exclusive means no other batch is writing the folder.
PRESENCE_LOCK = ".tangentbake-batch.lock"
# Failures that depend only on the input bytes, the options and the tool: an unchanged file is
# not retried (reported again from the manifest). Timeouts, crashes and out-of-memory depend on
# the machine and are always retried.
CACHED_FAILURES = frozenset({"input", "validation"})
# Bumped whenever the meaning of an output changes without the tool version changing.
TASK_FORMAT = 1
PAIRING_ERROR = "pairing"  # a LOW with several HIGHs, cages or namesakes: that pair fails, the run goes on


def library_method() -> str:
    from ..bake.options import TangentOptions

    return TangentOptions().method


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs (bake options are separate: they may differ per file).

    include / exclude: globs relative to SRC (walk.py); include defaults to every format
        ingest reads.
    format: ``glb`` or ``gltf`` (.gltf + .bin, textures copied beside).
    jobs: worker processes (0: one per CPU).
    timeout: seconds one file may take (None: no limit).
    max_memory: bytes of address space per worker (0: no limit).
    max_tasks_per_child: files a worker bakes before it is replaced.
    validate: also validate each output and its normal maps; errors fail the file.
    force: redo unchanged files too. prune: delete outputs whose input is gone from SRC (files
        the filters leave out are kept).
    rehash: hash every input even when its recorded status (size, mtime, ctime, inode) is unchanged.
    shard: (K, N): only the files in shard K of N (1-based, stable by path hash).
    scheduler: a Dask scheduler address (tcp://HOST:PORT) to run the files on.
    bake_maps: bake each ``NAME_low.*`` / ``NAME_high.*`` pair's normal map (pairs.py,
        docs/batch.md); the other meshes are baked as assets as usual.
    """

    include: tuple = DEFAULT_INCLUDE
    exclude: tuple = ()
    format: str = "glb"
    jobs: int = 0
    timeout: float | None = None
    max_memory: int = 0
    max_tasks_per_child: int = 250
    validate: bool = False
    force: bool = False
    prune: bool = False
    rehash: bool = False
    shard: tuple | None = None
    scheduler: str | None = None
    bake_maps: bool = False

    def __post_init__(self):
        if self.format not in OUTPUT_FORMATS:
            raise OptionsError(f"--format must be one of {', '.join(OUTPUT_FORMATS)}, got {self.format!r}")
        if int(self.jobs) < 0:
            raise OptionsError(f"--jobs must be 0 (one per CPU) or more, got {self.jobs}")
        if self.timeout is not None and not float(self.timeout) > 0:
            raise OptionsError(f"--timeout must be a positive number of seconds, got {self.timeout}")
        if int(self.max_memory) < 0:
            raise OptionsError("--max-memory must not be negative")
        if int(self.max_tasks_per_child) < 1:
            raise OptionsError(f"--max-tasks-per-child must be at least 1, got {self.max_tasks_per_child}")


@dataclass
class BatchResult:
    records: list = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return self.summary.get("exit_code", 0)


def options_hash(flat: dict, batch: BatchOptions, validate_settings) -> str:
    """What, besides the input bytes, decides an output's bytes."""
    key = {"bake": flat, "format": batch.format, "validate": validate_settings, "tool": __version__, "task": TASK_FORMAT}
    return blake2b(json.dumps(key, sort_keys=True).encode("utf-8"), digest_size=16).hexdigest()


def _outputs_intact(out_root: Path, outputs: dict) -> bool:
    """Every recorded output exists with its recorded size (and mtime, where one is recorded)."""
    root = os.fspath(out_root)
    for relative, (size, mtime_ns) in outputs.items():
        try:
            stat = os.stat(os.path.join(root, relative))
        except OSError:
            return False
        if stat.st_size != size or (mtime_ns is not None and stat.st_mtime_ns != mtime_ns):
            return False
    return True


def _output_stats(out_root: Path, output: str, files: list[str], own: set | None = None) -> dict:
    """{file: [size, mtime_ns]} for what a bake wrote. Textures copied beside a .gltf get no mtime:
    two .gltf in one folder share them and each bake copies them again, so an mtime would make
    the other .gltf look modified on every run, for ever."""
    # Plain strings: this runs in the parent once per file, where pathlib was a quarter of it.
    own = own if own is not None else {output, os.path.splitext(output)[0] + ".bin"}
    root = os.fspath(out_root)
    stats = {}
    for name in files:
        stat = os.stat(os.path.join(root, name))
        stats[name] = [stat.st_size, stat.st_mtime_ns if name in own else None]
    return stats


def _probe(folder: Path) -> None:
    """Create and remove a file of our own in ``folder`` (OSError when it cannot be written); a
    ".*.tmp" name, as the leftovers of a killed run that _clean_leftovers removes."""
    probe = os.path.join(folder, f".tangentbake-probe.{os.getpid()}.{time.time_ns()}.tmp")
    os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    os.unlink(probe)


def _clean_leftovers(out_root: Path) -> int:
    """Remove staging folders and writer temporaries a killed run left in OUT; returns how many."""
    from .worker import STAGE_PREFIX

    removed = 0
    for folder, directories, files in os.walk(out_root):
        for name in list(directories):
            if name.startswith(STAGE_PREFIX):
                import shutil

                shutil.rmtree(os.path.join(folder, name), ignore_errors=True)
                directories.remove(name)
                removed += 1
        for name in files:
            # tempfile names of the writer and the manifest: ".<final name>.<random>.tmp"
            if name.startswith(".") and name.endswith(".tmp"):
                try:
                    os.unlink(os.path.join(folder, name))
                    removed += 1
                except OSError:
                    pass
    return removed


def _remove_outputs(out_root: Path, outputs, claimed: set) -> list[str]:
    """Delete outputs no other entry claims, then folders left empty; returns what was deleted."""
    removed = []
    for relative in outputs:
        if relative in claimed:
            continue
        path = out_root / relative
        try:
            path.unlink()
            removed.append(relative)
        except FileNotFoundError:
            continue
        parent = path.parent
        while parent != out_root:
            try:
                parent.rmdir()  # only succeeds when empty
            except OSError:
                break
            parent = parent.parent
    return removed


class BatchRunner:
    def __init__(
        self,
        source,
        output,
        options: BatchOptions,
        base_bake: dict,
        config: BatchConfig = BatchConfig(),
        validate_settings=None,
        emit=lambda record: None,
        progress: Progress | None = None,
        should_stop=lambda: False,
        maps: dict | None = None,
    ):
        self.source = Path(source).resolve()
        self.output = Path(output).resolve()
        self.options = options
        map_base = None if maps is None else {**map_defaults(), **_only(config.bake_map, MAP_TYPES), **maps}
        self.resolver = OptionsResolver(config, base_bake, map_base)
        self.suffixes = {**_only(config.bake_map, PAIRING_TYPES), **_only(maps or {}, PAIRING_TYPES)}
        self.pairs: dict = {}  # LOW -> pairs.Pair (--bake-maps)
        self.unpaired: dict = {}  # relative -> why it has no partner (--bake-maps)
        self.validate_settings = validate_settings if options.validate else None
        self.emit = emit
        self.progress = progress
        self.should_stop = should_stop
        self.records: list[dict] = []
        self.counts = {"ok": 0, "failed": 0, "skipped": 0, "orphaned": 0, "pruned": 0}
        # Manifest entries whose input is still in the tree but not selected by this run's
        # filters: neither checked nor reported, their outputs and entries kept as they are.
        self.unselected = 0
        self.completed = 0  # tasks that came back from a worker
        self.first_result = self.last_result = None  # perf_counter() of the first and last of them

    # ------------------------------------------------------------------ planning

    def _check_source(self) -> None:
        """The folder checks that need nothing created (OUT is not touched)."""
        if not self.source.exists():
            raise OptionsError(f"{self.source}: source folder not found")
        if not self.source.is_dir():
            raise OptionsError(f"{self.source}: the source must be a folder (use `tangentbake bake` for one file)")
        if self.output == self.source:
            raise OptionsError(f"{self.output}: the output folder must differ from the source folder")
        if self.output.exists() and not self.output.is_dir():
            raise OptionsError(f"{self.output}: the output exists and is not a folder")

    def _prepare_output(self) -> None:
        """Create OUT (and its missing parents) and check it can be written; on failure, remove
        the folders this created, so a refused run leaves the file system as it was."""
        created = []
        folder = self.output
        while not os.path.lexists(folder) and folder != folder.parent:
            created.append(folder)
            folder = folder.parent
        try:
            self.output.mkdir(parents=True, exist_ok=True)
            _probe(self.output)
        except OSError as error:
            for folder in created:  # deepest first; only empty ones go
                try:
                    folder.rmdir()
                except OSError:
                    break
            raise OutputError(f"{self.output}: cannot write to the output folder ({error.strerror or error})") from None

    def _record(self, record: dict) -> None:
        pair = self.pairs.get(record["path"])
        if pair is not None and record["type"] == "file":
            record["type"] = "pair"
            record["high"], record["cage"], record["map"] = pair.high, pair.cage, pair.map
        elif record["path"] in self.unpaired and record["type"] == "file":
            record["unpaired"] = self.unpaired[record["path"]]
        self.records.append(record)
        if record["status"] in self.counts:
            self.counts[record["status"]] += 1
        self.emit(record)

    # ------------------------------------------------------------------ --bake-maps

    def _pair_up(self, walked: list, skip_dir) -> tuple[list, list]:
        """(the units: plain assets and pairs' LOWs, sorted; the selected HIGHs and cages
        without a LOW). Partners are found among every mesh of the tree, whatever the filters."""
        from .pairs import check_suffixes, plan_units

        self.suffixes = check_suffixes(self.suffixes)
        everything = walk(self.source, GlobSet(DEFAULT_INCLUDE, ignore_case=True), GlobSet(()), skip_dir)
        units = plan_units(walked, everything, self.suffixes, self.options.format, True)
        self.pairs = units.pairs
        self.unpaired = units.unpaired
        selected = sorted([*units.assets, *units.pairs])
        return selected, sorted(r for r in units.unpaired if r not in units.assets)

    def _unpaired(self, relative: str) -> None:
        record = {
            "type": "pair",
            "path": relative,
            "status": "unpaired",
            "reason": self.unpaired[relative],
            "output": None,
            "files": [],
            "error": None,
        }
        self._record(record)
        self._message(f"tangentbake: warning: {self.source / relative}: {self.unpaired[relative]}")

    def _pair_options(self, relative: str, options) -> tuple[object, dict]:
        """(BakeMapOptions, the flat options of the record and the manifest) of the pair whose LOW
        is ``relative``: the bake-map options, and of the bake options those bake-map has.

        bake-map's --method replaces LOW's own TANGENT; without it LOW's valid TANGENT is kept
        and bake's default method bakes the rest. So a pair gets --method M when --method is
        not the default or --replace-tangents is given, and no --method otherwise: ``batch --method M``
        is ``bake-map --method M``, plain ``batch`` is plain ``bake-map``."""
        from ..bakemap.options import BakeMapOptions

        pair = self.pairs[relative]
        flat_map = self.map_options_of[relative]
        bake = flat_options(options)
        default_method = library_method()
        method = bake["method"] if bake["overwrite"] or bake["method"] != default_method else None
        map_options = BakeMapOptions(
            size=tuple(flat_map["size"]),
            distance=flat_map["distance"],
            cage=None if pair.cage is None else str(self.source / pair.cage),
            method=method,
            samples=flat_map["samples"],
            space=flat_map["space"],
            green=flat_map["green"],
            depth=flat_map["depth"],
            dilate=flat_map["dilate"],
            unwrap=bake["unwrap"],
            crease=bake["crease"],
        )
        flat = {**flat_map, "method": method, "crease": bake["crease"], "unwrap": bake["unwrap"]}
        return map_options, flat

    def run(self) -> BatchResult:
        self.pool = None
        try:
            return self._run()
        except OSError as error:
            # The file system failed under us (disk full, folder removed): one line, not a
            # traceback. The manifest is still one the next run trusts.
            where = error.filename or self.output
            raise OutputError(f"{where}: batch stopped: {error.strerror or error}") from None
        finally:
            if self.pool is not None:  # started early, then the walk or the manifest failed
                self.pool.close()

    def _run(self) -> BatchResult:
        started = time.perf_counter()
        # Everything that can refuse the run (exit 2: folders, globs, bake options, scheduler) is
        # checked before OUT is touched: a refused run leaves no lock, journal or manifest, and
        # no OUT where there was none.
        self._check_source()
        shard = self.options.shard
        # The default include matches extensions in any case (MODEL.OBJ from a Windows tree);
        # globs given by the user are case-sensitive, as paths are.
        include = GlobSet(self.options.include, "--include glob", ignore_case=tuple(self.options.include) == DEFAULT_INCLUDE)
        exclude = GlobSet(self.options.exclude, "--exclude glob")
        self.resolver.check()
        if self.options.bake_maps:
            self.resolver.check_maps()
        if self.options.scheduler:
            from .cluster import check_scheduler

            check_scheduler(self.options.scheduler)
        if not self.options.scheduler and (self.options.force or not Manifest(self.output, shard).path.exists()):
            # A first run (or --force) has work for certain: start the zygote's imports (about
            # 0.45 s, the largest part of a small tree's start-up) before walking the tree.
            self._start_pool()
        skip_dir = self.output if self.source in self.output.parents else None
        walked = walk(self.source, include, exclude, skip_dir)
        partners = []
        if self.options.bake_maps:
            walked, partners = self._pair_up(walked, skip_dir)
        mine = [r for r in walked if shard is None or shard_of(r, shard[1]) == shard[0]]
        partners = [r for r in partners if shard is None or shard_of(r, shard[1]) == shard[0]]
        # Every selected file's options (the command line's with the overrides that match it),
        # so a combination out of range is refused now, not after OUT was touched.
        options_of = {relative: self.resolver.options_for(relative) for relative in mine}
        out_of = {relative: output_path(relative, self.options.format) for relative in mine}
        self.map_options_of = {}
        for relative in mine:
            pair = self.pairs.get(relative)
            if pair is not None:
                flat = self.resolver.map_options_for(relative)
                self.map_options_of[relative] = flat
                if flat["space"] == "object" or flat.get("green", "opengl") != "opengl":
                    # an object-space map has no tangents to be written with, and glTF's
                    # normalTexture is OpenGL green: such a map is written alone
                    pair.mesh = None
                out_of[relative] = pair.mesh or pair.map

        self._prepare_output()
        manifest = Manifest(self.output, shard).open()
        presence = os.open(self.output / PRESENCE_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            leftovers = 0
            try:
                # Only when no other batch (another shard) is writing OUT may its hidden
                # temporaries be treated as leftovers of a killed run.
                fcntl.flock(presence, fcntl.LOCK_EX | fcntl.LOCK_NB)
                leftovers = _clean_leftovers(self.output)
            except BlockingIOError:
                pass
            fcntl.flock(presence, fcntl.LOCK_SH)
            for warning in manifest.warnings:
                self._message(f"tangentbake: warning: {warning}")
            if self.pool is None and not self.options.scheduler and any(r not in manifest.entries for r in mine):
                # Some file is new: there will be work, so the zygote's imports can run on
                # another core while we hash.
                self._start_pool()
            for relative in partners:  # a HIGH or cage without its LOW: reported, nothing written
                self._unpaired(relative)
            for relative in mine:  # a LOW without its HIGH: baked as a plain asset, and said so
                if relative in self.unpaired:
                    self._message(f"tangentbake: warning: {self.source / relative}: {self.unpaired[relative]}")
            try:
                tasks, plan = self._plan(mine, out_of, options_of, manifest)
                planned_at = time.perf_counter()
                unfinished = self._execute(tasks, plan, manifest)
            finally:
                if self.pool is not None:
                    self.pool.close()
            run_seconds = time.perf_counter() - planned_at
            interrupted = unfinished > 0 or self.should_stop()
            # Entries this run did not select: an input still in the tree was left out by the
            # filters (kept as it is); only one gone from the tree is orphaned.
            present = Presence(self.source, skip_dir)
            selected = set(mine)
            gone = []
            for relative in sorted(set(manifest.entries) - selected):
                if present(relative):
                    self.unselected += 1
                else:
                    gone.append(relative)
            if not interrupted:
                self._orphans(gone, manifest)
            if tasks:
                sync_filesystem(self.output)  # outputs on disk before the manifest says so
            manifest.compact(force=False)  # a run that changed nothing writes nothing
        finally:
            os.close(presence)
            manifest.close()
        elapsed = time.perf_counter() - started
        summary = {
            "type": "summary",
            "files": len(mine),
            **self.counts,
            **(
                {
                    "pairs": sum(1 for r in self.records if r["type"] == "pair" and r["status"] != "unpaired"),
                    "unpaired": len(partners) + sum(1 for r in mine if r in self.unpaired),
                }
                if self.options.bake_maps
                else {}
            ),
            "unselected": self.unselected,
            "interrupted": interrupted,
            "not_run": unfinished,
            "tasks": len(tasks),
            "workers_started": getattr(self, "workers_started", 0),
            "jobs": self._jobs(),
            "scheduler": self.options.scheduler,
            "shard": None if shard is None else f"{shard[0]}/{shard[1]}",
            "seconds": round(elapsed, 3),
            "plan_seconds": round(planned_at - started, 3),
            "run_seconds": round(run_seconds, 3),
            # Files baked (or failed in a worker) per second of the run phase.
            "files_per_second": round(self.completed / run_seconds, 2) if self.completed and run_seconds > 0 else None,
            # Start-up (imports of the worker processes, planning) and the rate once running.
            "first_result_seconds": round(self.first_result - started, 3) if self.first_result else None,
            "steady_files_per_second": (
                round((self.completed - 1) / (self.last_result - self.first_result), 2)
                if self.completed > 1 and self.last_result > self.first_result
                else None
            ),
            "peak_worker_rss_mb": max((r.get("peak_rss_mb") or 0 for r in self.records), default=0) or None,
            "leftovers_removed": leftovers,
            "tool_version": __version__,
        }
        summary["exit_code"] = 130 if interrupted else (1 if self.counts["failed"] else 0)
        return BatchResult(records=self.records, summary=summary)

    def _start_pool(self) -> None:
        from .pool import LocalPool

        self.pool = LocalPool(self._jobs(), self.options.timeout, self.options.max_memory, self.options.max_tasks_per_child)
        self.pool.prestart()

    def _jobs(self) -> int:
        return self.options.jobs or default_jobs()

    def _message(self, text: str) -> None:
        if self.progress is not None:
            self.progress.message(text)

    def _plan(self, mine, out_of, options_of, manifest):
        """(the tasks to run, the plan of each: why it runs, its hashes and options); the inputs
        that cannot run (collisions, ambiguous pairs) fail now, the unchanged ones are recorded."""
        by_output, colliding, ambiguous = self._collisions(mine, out_of)
        prints = self._fingerprints([r for r in mine if r not in colliding and r not in ambiguous], manifest)
        # flat options and their hash, once per distinct options object (the resolver returns one
        # object per set of matching overrides)
        keyed: dict[int, tuple] = {}
        tasks, plan = [], {}
        for relative in mine:
            pair = self.pairs.get(relative)
            if relative in colliding or relative in ambiguous:
                self._fail_unplannable(relative, pair, out_of, by_output, relative in colliding, manifest)
                continue
            options = options_of[relative]
            map_options = None
            if pair is None:
                known = keyed.get(id(options))
                if known is None or known[0] is not options:
                    flat = flat_options(options)
                    known = keyed[id(options)] = (options, flat, options_hash(flat, self.options, self.validate_settings))
                _, flat, key = known
            else:
                map_options, flat = self._pair_options(relative, options)
                # The members' roles and the outputs' names are part of what decides the bytes
                # (the .glb embeds the map's name).
                roles = {"high": pair.high, "cage": pair.cage, "map": pair.map, "mesh": pair.mesh}
                key = options_hash({**flat, "pair": roles}, self.options, self.validate_settings)
            input_hash, inputs = prints[relative]
            entry = manifest.entries.get(relative)
            reason = self._change(entry, input_hash, key)
            if reason is None:
                self._unchanged(relative, entry, inputs, input_hash, flat, out_of[relative], manifest)
                continue
            plan[relative] = {
                "reason": reason,
                "input_hash": input_hash,
                "inputs": inputs,
                "options_hash": key,
                "flat": flat,
                "output": out_of[relative],
            }
            tasks.append(self._task(relative, pair, options, map_options, out_of[relative]))
        return tasks, plan

    def _collisions(self, mine, out_of):
        """(inputs of each output, inputs whose output another input writes too, pairs whose
        members are ambiguous). Two inputs that map to one output (x.obj and x.ply -> x.glb)
        cannot both be written; a pair writes its map and its mesh: either may meet another's output."""
        by_output: dict[str, list[str]] = {}
        for relative in mine:
            pair = self.pairs.get(relative)
            for output in pair.outputs if pair is not None else [out_of[relative]]:
                by_output.setdefault(output, []).append(relative)
        colliding = {r for group in by_output.values() if len(group) > 1 for r in group}
        ambiguous = {r for r, pair in self.pairs.items() if pair.error is not None and r not in colliding}
        return by_output, colliding, ambiguous

    def _fingerprints(self, candidates, manifest) -> dict:
        """(input hash, inputs' stats) of each candidate input."""
        from .hashing import fingerprint as compute
        from .hashing import pair_fingerprint, reference_time, unchanged

        # Taken before any input is stat'ed: only a status older than this is recorded as settled.
        reference = reference_time(manifest.lock_fd)
        source = str(self.source)
        rehash = self.options.rehash

        def cached_inputs(relative):
            entry = manifest.entries.get(relative)
            return entry.get("inputs") if entry else None

        def fingerprint(relative):
            if relative in self.pairs:
                return pair_fingerprint(source, self.pairs[relative].members, cached_inputs(relative), rehash, reference)
            return compute(source, relative, cached_inputs(relative), rehash, reference)

        # The status first: an input whose every file has its recorded settled status is
        # decided without reading a byte (a no-change run is one stat per file). A pair's
        # members are found again every run, so pairs always go through pair_fingerprint.
        prints = {}
        if not rehash:
            for relative in candidates:
                if relative not in self.pairs:
                    known = unchanged(source, relative, cached_inputs(relative))
                    if known is not None:
                        prints[relative] = known
        rest = [r for r in candidates if r not in prints]
        if len(rest) > 1:
            # Hashing is I/O and hashlib releases the GIL on large buffers: a few threads overlap it.
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=8) as pool:
                prints.update(zip(rest, pool.map(fingerprint, rest)))
        else:
            prints.update((relative, fingerprint(relative)) for relative in rest)
        return prints

    def _fail_unplannable(self, relative, pair, out_of, by_output, collides: bool, manifest) -> None:
        """Fail an input whose output another input writes too, or a pair with ambiguous members."""
        from .worker import error_record

        if collides:
            mine_out = pair.outputs if pair is not None else [out_of[relative]]
            shared = next(o for o in mine_out if len(by_output[o]) > 1)
            others = [r for r in by_output[shared] if r != relative]
            error = error_record(
                "collision",
                f"{self.source / relative}: its output {shared} is also the output of "
                f"{', '.join(others)}; rename one of them or --exclude it",
                2,
            )
        else:
            error = error_record(PAIRING_ERROR, f"{self.source / relative}: {pair.error}", 2)
        self._fail_now(relative, out_of[relative], manifest, error)

    def _change(self, entry, input_hash, key) -> str | None:
        """Why an input runs again (its manifest ``entry``, None if new), or None when it need not."""
        if entry is None:
            return "new"
        if entry.get("input_hash") != input_hash:
            return "input changed"
        if entry.get("options_hash") != key:
            return "options changed"
        if not _outputs_intact(self.output, entry.get("outputs", {})):
            return "output missing or modified"
        if self.options.force:
            return "forced"
        return None

    def _unchanged(self, relative, entry, inputs, input_hash, flat, output, manifest) -> None:
        """Record an input that need not run: skipped, or its earlier failure again (same bytes,
        same options, same tool: the same failure, without redoing it)."""
        if entry.get("inputs") != inputs:
            manifest.set(relative, {**entry, "inputs": inputs})  # refreshed stats only
        failed = entry.get("status") == "failed"
        record = {"type": "file", "path": relative, "status": "failed" if failed else "skipped", "reason": "unchanged"}
        if failed:
            record["cached"] = True
        record.update(
            {
                "output": output,
                "files": [] if failed else sorted(entry.get("outputs", {})),
                "error": entry["error"] if failed else None,
                "options": flat,
                "counts": None if failed else entry.get("counts"),
                "timings": None,
                "input_hash": input_hash,
            }
        )
        self._record(record)
        if failed:
            self._message(f"tangentbake: {entry['error']['code']}: {entry['error']['message']} (unchanged since the last run)")

    def _task(self, relative, pair, options, map_options, output) -> dict:
        """What a worker is handed for one input (worker.run_task)."""
        if pair is not None:
            return {
                "kind": "pair",
                "relative": relative,
                "source": str(self.source / relative),
                "high": str(self.source / pair.high),
                "output": str(self.output / output),
                "map_output": str(self.output / pair.map),
                "mesh_output": None if pair.mesh is None else str(self.output / pair.mesh),
                "out_root": str(self.output),
                "map_options": map_options,
                # validate checks a mesh and its maps; an object-space map alone is not one
                "validate": self.validate_settings if pair.mesh is not None else None,
                "durable": bool(self.options.scheduler),
            }
        return {
            "relative": relative,
            "source": str(self.source / relative),
            "output": str(self.output / output),
            "out_root": str(self.output),
            "options": options,
            "validate": self.validate_settings,
            # Local workers skip the fsync of each output; the whole folder is flushed once
            # before the manifest is compacted (_run). Cluster workers write on other
            # machines, where our flush cannot reach, so they fsync every file.
            "durable": bool(self.options.scheduler),
        }

    # ------------------------------------------------------------------ running

    def _execute(self, tasks, plan, manifest) -> int:
        if self.progress is not None:
            self.progress.total = len(tasks)
            self.progress.started = self.progress.clock()

        def on_result(task, result):
            now = time.perf_counter()
            self.first_result = self.first_result or now
            self.last_result = now
            self._finish(task, result, plan[task["relative"]], manifest)

        tick = self.progress.tick if self.progress is not None else (lambda: None)
        if not tasks:
            self.workers_started = 0
            return 0
        if self.options.scheduler:
            from .cluster import run_on_cluster

            unfinished, self.workers_started = run_on_cluster(
                self.options.scheduler, tasks, self.options, on_result, self.should_stop, tick
            )
            return unfinished
        from .pool import LocalPool

        pool = self.pool or LocalPool(
            self._jobs(), self.options.timeout, self.options.max_memory, self.options.max_tasks_per_child
        )
        unfinished = pool.run(tasks, on_result, self.should_stop, tick)
        self.workers_started = pool.workers_started
        return unfinished

    def _claimed(self, manifest, excluding: str) -> set:
        claimed = set()
        for relative, entry in manifest.entries.items():
            if relative != excluding:
                claimed.update(entry.get("outputs", {}))
        return claimed | other_manifest_outputs(self.output, manifest.path)

    def _fail_now(self, relative, output, manifest, error, result=None, planned=None):
        entry = manifest.entries.get(relative)
        removed = []
        still_current = (
            entry is not None
            and entry.get("status", "ok") == "ok"
            and planned is not None
            and entry.get("input_hash") == planned["input_hash"]
            and entry.get("options_hash") == planned["options_hash"]
            and _outputs_intact(self.output, entry.get("outputs", {}))
        )
        if entry is not None and not still_current:
            # The old output was made from other bytes or options: it must not look current.
            manifest.delete(relative)
            removed = _remove_outputs(self.output, entry.get("outputs", {}), self._claimed(manifest, relative))
        if planned is not None and not still_current and error["code"] in CACHED_FAILURES:
            manifest.set(
                relative,
                {
                    "status": "failed",
                    "input_hash": planned["input_hash"],
                    "options_hash": planned["options_hash"],
                    "tool_version": __version__,
                    "inputs": planned["inputs"],
                    "outputs": {},
                    "options": planned["flat"],
                    "error": error,
                },
            )
        record = {
            "type": "file",
            "path": relative,
            "status": "failed",
            "reason": planned["reason"] if planned else None,
            "output": output,
            "files": [],
            "error": error,
            "options": planned["flat"] if planned else None,
            "counts": None,
            "timings": None,
            "input_hash": planned["input_hash"] if planned else None,
        }
        if result is not None:
            record["timings"] = {"wall": result.get("seconds")}
            record["peak_rss_mb"] = result.get("peak_rss_mb")
            if result.get("validation") is not None:
                record["validation"] = result["validation"]
        if removed:
            record["removed_stale"] = removed
        self._record(record)
        self._message(f"tangentbake: {error['code']}: {error['message']}")
        if self.progress is not None and result is not None:
            self.progress.advance(failed=True)

    def _finish(self, task, result, planned, manifest) -> None:
        self.completed += 1
        relative = task["relative"]
        output = planned["output"]
        if result["status"] != "ok":
            self._fail_now(relative, output, manifest, result["error"], result, planned)
            return
        summary = result["summary"]
        pair = task.get("kind") == "pair"
        # A pair's files are all its own (no texture shared with another output): each has its mtime.
        outputs = _output_stats(self.output, output, result["files"], set(result["files"]) if pair else None)
        old = manifest.entries.get(relative)
        from .hashing import add_dependencies

        if pair:
            counts = {
                "primitives": len(summary["primitives"]),
                "tangents": summary["tangents"],
                "high_triangles": summary["high_triangles"],
                "texels": summary["texels"],
            }
        else:
            counts = summary["totals"]
            input_hash, inputs = add_dependencies(str(self.source), relative, planned["inputs"], summary.get("depends_on", []))
            planned = {**planned, "input_hash": input_hash, "inputs": inputs}
        manifest.set(
            relative,
            {
                "status": "ok",
                "input_hash": planned["input_hash"],
                "options_hash": planned["options_hash"],
                "tool_version": __version__,
                "inputs": planned["inputs"],
                "outputs": outputs,
                "options": planned["flat"],
                "counts": counts,
            },
        )
        if old is not None:
            # Outputs the old version had and the new one does not (e.g. a texture it no longer uses).
            stale = set(old.get("outputs", {})) - set(outputs)
            if stale:
                _remove_outputs(self.output, sorted(stale), self._claimed(manifest, ""))
        timings = dict(summary["timings"])
        timings["wall"] = result["seconds"]
        record = {
            "type": "file",
            "path": relative,
            "status": "ok",
            "reason": planned["reason"],
            "output": output,
            "files": result["files"],
            "error": None,
            "options": planned["flat"],
            "counts": counts,
            "timings": timings,
            "input_hash": planned["input_hash"],
            "peak_rss_mb": result.get("peak_rss_mb"),
        }
        if result.get("validation") is not None:
            record["validation"] = result["validation"]
        if summary.get("carried"):  # input damage the output keeps, named (code, severity, pointer)
            record["carried"] = summary["carried"]
        if pair:
            if summary["warnings"]:
                record["warnings"] = summary["warnings"]
        else:
            kept = [p["name"] for p in summary["primitives"] if p["status"] == "kept"]
            if kept:
                record["kept_tangents"] = kept
        if pair:
            kept = [p["name"] for p in summary["primitives"] if p["tangents"] == "file"]
            if kept:
                record["kept_tangents"] = kept
        self._record(record)
        if self.progress is not None:
            self.progress.advance()

    # ------------------------------------------------------------------ orphans

    def _orphans(self, gone: list, manifest) -> None:
        """Report (or with --prune delete) the outputs of entries whose input is gone from the tree."""
        for relative in gone:
            entry = manifest.entries[relative]
            if entry.get("status") == "failed":
                manifest.delete(relative)  # a failure without an input is nothing to report
                continue
            files = sorted(entry.get("outputs", {}))
            if self.options.prune:
                manifest.delete(relative)
                removed = _remove_outputs(self.output, files, self._claimed(manifest, relative))
                self._record(
                    {
                        "type": "file",
                        "path": relative,
                        "status": "pruned",
                        "reason": "input vanished",
                        "output": None,
                        "files": removed,
                        "error": None,
                    }
                )
            else:
                self._record(
                    {
                        "type": "file",
                        "path": relative,
                        "status": "orphaned",
                        "reason": "input vanished",
                        "output": None,
                        "files": files,
                        "error": None,
                    }
                )


def run_batch(
    source,
    output,
    options: BatchOptions = BatchOptions(),
    bake=None,
    config: BatchConfig = BatchConfig(),
    maps: dict | None = None,
    **kwargs,
) -> BatchResult:
    """Library entry point: bake every matching file of ``source`` into ``output``.

    bake: a flat dict of bake option names (method, weight, crease, unwrap, overwrite) or a
    BakeOptions; per-glob overrides of ``config`` apply on top. maps (with
    ``options.bake_maps``): a flat dict of bake-map option names (size, distance, samples,
    space, green, depth, dilate) and suffixes (low_suffix, high_suffix, cage_suffix,
    map_suffix), over the config's [batch.bake_map]. kwargs go to BatchRunner (emit, progress,
    should_stop, validate_settings).
    """
    from ..bake.options import BakeOptions
    from .config import library_defaults

    if bake is None:
        base = {**library_defaults(), **config.bake}
    elif isinstance(bake, BakeOptions):
        base = flat_options(bake)
    else:
        base = {**library_defaults(), **config.bake, **bake}
    return BatchRunner(source, output, options, base, config, maps=maps, **kwargs).run()


__all__ = ["BatchOptions", "BatchResult", "BatchRunner", "run_batch", "default_jobs"]
