"""Batch: bake whole asset trees, in parallel worker processes or on a Dask cluster, incrementally.

``run_batch(source, output, BatchOptions(...))`` is the library entry point; ``tangentbake
batch`` (command.py) is the command line. See docs/batch.md for the manifest and report formats.

The names below are loaded on first use: the worker processes import this package for
batch.worker alone, and every import there delays the first file of a batch.
"""

from ..lazy import exports as _exports

__all__ = ["BatchOptions", "BatchResult", "run_batch"]
__getattr__ = _exports(__name__, dict.fromkeys(__all__, ".runner"))
