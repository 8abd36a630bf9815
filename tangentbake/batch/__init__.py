"""Batch: bake whole asset trees, in parallel worker processes or on a Dask cluster, incrementally.

``run_batch(source, output, BatchOptions(...))`` is the library entry point; ``tangentbake
batch`` (command.py) is the command line. See docs/batch.md for the manifest and report formats.
"""

from .runner import BatchOptions, BatchResult, run_batch

__all__ = ["BatchOptions", "BatchResult", "run_batch"]
