"""Batch: bake whole asset trees, in parallel worker processes or on a Dask cluster, incrementally.

``run_batch(source, output, BatchOptions(...))`` is the library entry point; ``tangentbake
batch`` (command.py) is the command line. See docs/batch.md for the manifest and report formats.

The names below are loaded on first use: the worker processes import this package for
batch.worker alone, and every import there delays the first file of a batch.
"""

__all__ = ["BatchOptions", "BatchResult", "run_batch"]


def __getattr__(name):
    if name in __all__:
        from . import runner

        return getattr(runner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
