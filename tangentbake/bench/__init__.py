"""Measurements behind ``tangentbake bench``: speed, accuracy, agreement and stability.

Kernels only (arrays in, numbers out, no I/O), so tests and the docs report can call them:

    metrics.py    angle errors and the output-contract checks (finite, unit, orthogonal, w)
    accuracy.py   error against the analytic truth of tangentbake.bench.generate meshes
    agreement.py  per-corner agreement with --method mikktspace on any mesh
    timing.py     wall time of bake_tangents per method
    sweeps.py     stability sweeps towards degeneracy, and their breaking points
    suite.py      the generated mesh set and the whole measurement run the command prints
    chart.py      matplotlib charts (imported lazily: matplotlib is the optional `chart` extra)
    command.py    the click command
    report.py     regenerates the tables and charts in docs/ (python -m tangentbake.bench.report)
"""

from ..lazy import exports as _exports

__all__ = ["CONFIGURATIONS", "Configuration"]
__getattr__ = _exports(__name__, dict.fromkeys(__all__, ".metrics"))  # the CLI's --help stays without numpy
