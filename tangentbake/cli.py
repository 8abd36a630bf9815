"""The command line: the click group, its lazy command table and the one error path.

Each command builds its options, calls the library, prints. Library errors become one line on
stderr and their exit code (2 for input and usage errors); JSON goes to stdout, progress and
summaries to stderr.
"""

from __future__ import annotations

import sys

import click

from . import __version__
from .cli_options import (
    CONTEXT,
    error_line,
    fail,
)
from .errors import TangentbakeError


class _LazyGroup(click.Group):
    """A group whose other commands are imported only when they run (or when --help lists them).

    Importing every command module up front pulled in numpy, the batch runner and the
    validators for any call: 0.22 s before `tangentbake bake` did any work.
    """

    LAZY = {
        "bake": ("tangentbake.bake.command", "bake"),
        "bake-map": ("tangentbake.bakemap.command", "bake_map"),
        "batch": ("tangentbake.batch.command", "batch"),
        "bench": ("tangentbake.bench.command", "bench"),
        "convert": ("tangentbake.convert.command", "convert"),
        "explain": ("tangentbake.validate.command", "explain"),
        "preview": ("tangentbake.preview.command", "preview"),
        "validate": ("tangentbake.validate.command", "validate"),
    }

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """click's main, with every way out on one line: usage errors (a folder given as the
        input, an unknown option) as ``tangentbake: error: ...`` with exit 2 instead of click's
        three-line usage block, and an unexpected exception (a bug) as one line with exit 3
        (TANGENTBAKE_TRACEBACK=1 shows the traceback)."""
        _one_blas_thread()
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.ClickException as error:
            if type(error).__name__ == "NoArgsIsHelpError":  # a bare `tangentbake`: the help
                click.echo(error.format_message(), err=True)
                sys.exit(error.exit_code)
            ctx = getattr(error, "ctx", None)
            if isinstance(error, click.NoSuchOption) and error.possibilities and ctx is not None:
                error.possibilities = _current_spellings(ctx.command, error.possibilities)
            message = error.format_message()
            if ctx is not None and isinstance(error, click.UsageError):
                message += f" (see '{ctx.command_path} --help')"
            error_line(message)
            sys.exit(error.exit_code)
        except click.exceptions.Abort:
            error_line("aborted")
            sys.exit(130)
        except KeyboardInterrupt:
            error_line("interrupted")
            sys.exit(130)
        except TangentbakeError as error:  # every command's library errors end here
            fail(error)
        except OSError as error:  # the file system refused (disk full, permissions): not a bug
            where = f"{error.filename}: " if error.filename else ""
            error_line(f"{where}{error.strerror or error}")
            sys.exit(2)
        except Exception as error:  # a bug: still one line, never a traceback in a build log
            import os

            if os.environ.get("TANGENTBAKE_TRACEBACK") == "1":
                raise
            error_line(f"internal error (a bug; please report it): {type(error).__name__}: {error}")
            sys.exit(3)
        sys.exit(code if isinstance(code, int) else 0)

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.LAZY))

    def get_command(self, ctx, name):
        command = super().get_command(ctx, name)
        if command is None and name in self.LAZY:
            import importlib

            module, attribute = self.LAZY[name]
            command = getattr(importlib.import_module(module), attribute)
            _one_vocabulary(command)
            self.add_command(command, name)
        return command

    def resolve_command(self, ctx, args):
        """click's, with the closest command named for a mistyped one (``bak``: did you mean bake?)."""
        name = args[0] if args else ""
        if name and not name.startswith("-") and self.get_command(ctx, name) is None:
            from .cli_options import suggestion

            known = self.list_commands(ctx)
            lowered = name.lower()
            if lowered in known:  # commands are case-insensitive too, as every choice is
                return super().resolve_command(ctx, [lowered, *args[1:]])
            ctx.fail(f"no such command {name!r}; the commands are {', '.join(known)}{suggestion(name, known)}")
        return super().resolve_command(ctx, args)


def _one_blas_thread() -> None:
    """One OpenBLAS thread in the command-line process, unless the caller chose a number.

    numpy's OpenBLAS starts its thread pool when numpy is imported, and no stage hands it work
    (the kernels are numpy's own loops and the package's C; preview and the writers keep off
    BLAS so that no output depends on it): on the 2-core machine of docs/benchmarks.md
    ("Start-up") the pool cost 50-150 ms of every command's start-up under load. batch's workers
    already run with one thread (batch/pool.py), and the reader and unwrap children inherit this.
    """
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _current_spellings(command, flags) -> list[str]:
    """``flags`` (click's guesses for a mistyped option) with each deprecated spelling replaced
    by the option it stands for: --overwrit suggests --replace-tangents, not --overwrite."""
    current = {}
    for param in command.params:
        for flag, _ in getattr(param, "aliases", ()):
            current[flag] = param.opts[-1]
    return list(dict.fromkeys(current.get(flag, flag) for flag in flags))


def _one_vocabulary(command) -> None:
    """Every choice of ``command`` read as cli_options.Choice reads one (case-insensitive, a
    "did you mean" for a mistyped value), whichever module declared it."""
    from .cli_options import Choice

    for param in command.params:
        if type(param.type) is click.Choice:
            param.type = Choice(param.type.choices)


@click.group(cls=_LazyGroup, context_settings=CONTEXT)
@click.version_option(__version__, "--version", prog_name="tangentbake")
def main():
    """Bake tangent frames into meshes (MikkTSpace/glTF conventions), validate them, preview them.

    \b
    Example:
      tangentbake bake model.obj -o model.glb
    """
    from ._malloc import tune_process_memory

    tune_process_memory()


if __name__ == "__main__":  # pragma: no cover
    main()
