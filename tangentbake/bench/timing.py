"""Wall time of the tangent stage (bake_tangents) per configuration, in this process.

The fastest of ``repeats`` runs is the figure reported: on a shared machine, load from other
processes only ever adds time, so the minimum is the least noisy estimate of the cost itself;
the median is kept beside it to show the spread. One untimed run of every configuration on a
tiny mesh comes first (``warm_up``) so lazy imports (scipy.sparse) are not charged to the first
mesh measured.
"""

from __future__ import annotations

import statistics
import time

from ..mesh import Primitive
from ..tangents import bake_tangents
from .generate import torus
from .metrics import Configuration


def timed_bake(primitive: Primitive, configuration: Configuration, repeats: int = 3):
    """(best seconds, median seconds, baked primitive of the last run)."""
    times = []
    baked = None
    for _ in range(max(1, int(repeats))):
        start = time.perf_counter()
        baked = bake_tangents(primitive, configuration.options)
        times.append(time.perf_counter() - start)
    return min(times), statistics.median(times), baked


def warm_up(configurations) -> None:
    primitive, _ = torus(8, 4)
    for configuration in configurations:
        bake_tangents(primitive, configuration.options)
