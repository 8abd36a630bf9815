"""Charts of the bench results (matplotlib, the optional ``chart`` extra, imported lazily).

Both charts use log axes and a floor: an error of exactly 0 (an affine plane baked exactly, or
mikktspace against itself) is drawn at the floor instead of disappearing from a log plot.
"""

from __future__ import annotations

import math

from ..errors import MissingDependency

ERROR_FLOOR = 1e-10
STABILITY_FLOOR = 1e-14
MARKERS = {"exact": "o", "seed": "s", "mikktspace": "D"}
# colour says the method, line style the weight: seven lines stay apart where they overlap
COLOURS = {"exact": "tab:blue", "seed": "tab:orange", "mikktspace": "tab:red"}
STYLES = {"angle": "-", "area": "--", "uniform": ":", None: "-"}


def require_matplotlib():
    """The pyplot module with a file-only backend; MissingDependency when matplotlib is absent."""
    try:
        import matplotlib
    except ImportError:
        raise MissingDependency("matplotlib", "bench --chart", extra="chart") from None
    matplotlib.use("Agg")  # never open a window; works without a display
    import matplotlib.pyplot as pyplot

    return pyplot


def _floor(value, floor):
    if value is None or not math.isfinite(value):
        return None
    return max(value, floor)


def _plain_ticks(axis):
    from matplotlib.ticker import FuncFormatter

    plain = FuncFormatter(lambda value, _: f"{value:g}")
    axis.xaxis.set_major_formatter(plain)
    axis.yaxis.set_major_formatter(plain)
    axis.xaxis.set_minor_formatter(FuncFormatter(lambda value, _: ""))
    axis.yaxis.set_minor_formatter(FuncFormatter(lambda value, _: ""))


def _grid(pyplot, count, width=4.2, height=3.4):
    columns = min(3, count)
    rows = math.ceil(count / columns)
    figure, axes = pyplot.subplots(rows, columns, figsize=(width * columns, height * rows), squeeze=False)
    flat = [a for row in axes for a in row]
    for extra in flat[count:]:
        extra.set_visible(False)
    return figure, flat[:count]


def speed_accuracy(rows: list[dict], path: str, title: str | None = None) -> None:
    """One panel per mesh: throughput (M triangles/s) against mean error, one line per configuration
    through the mesh sizes measured. Written to ``path`` (format from its extension).

    The mean, not p99: on the symmetric generated meshes almost every vertex is exact and the p99
    jumps between the pole rows and zero as the resolution changes; the mean shows convergence."""
    pyplot = require_matplotlib()
    meshes = list(dict.fromkeys(row["mesh"] for row in rows))
    figure, axes = _grid(pyplot, len(meshes))
    for axis, mesh in zip(axes, meshes):
        mine = [row for row in rows if row["mesh"] == mesh]
        reference = mine[0]["reference"] if mine else "analytic"
        for label in dict.fromkeys(row["configuration"] for row in mine):
            points = sorted((row for row in mine if row["configuration"] == label), key=lambda r: r["triangles"])
            xs = [row["mtri_per_s"] for row in points]
            ys = [_floor(row["mean"], ERROR_FLOOR) for row in points]
            first = points[0]
            axis.plot(
                xs,
                [y if y is not None else math.nan for y in ys],
                marker=MARKERS[first["method"]],
                color=COLOURS[first["method"]],
                linestyle=STYLES[first["weight"]],
                label=label,
                linewidth=1,
                markersize=5,
                alpha=0.8,
            )
        axis.set_xscale("log")
        axis.set_yscale("log")
        _plain_ticks(axis)
        axis.set_title(mesh if len(mesh) < 40 else "..." + mesh[-37:], fontsize=9)
        axis.set_xlabel("speed, M triangles / s (faster ->)", fontsize=8)
        axis.set_ylabel(
            "mean angle to " + ("analytic tangent" if reference == "analytic" else "mikktspace") + ", deg", fontsize=8
        )
        axis.grid(True, which="both", alpha=0.3)
        axis.tick_params(labelsize=7)
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower right", fontsize=8, ncol=1)
    figure.suptitle(title or "tangentbake bench: speed against accuracy (lines join mesh sizes)", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    pyplot.close(figure)


def stability(results: list[dict], path: str) -> None:
    """One panel per sweep: largest error against the degeneracy parameter, per configuration.
    Values whose output broke the contract (non-finite, non-unit, not orthogonal, bad w) get a
    black cross; errors above 180 deg (no output at all) are drawn at 180."""
    pyplot = require_matplotlib()
    figure, axes = _grid(pyplot, len(results), width=4.4, height=3.3)
    for axis, result in zip(axes, results):
        values = result["values"]
        # the clean offset 0 has no log position; scale sweeps alternate small and large factors,
        # so points are drawn in x order
        keep = sorted((i for i, v in enumerate(values) if v > 0), key=lambda i: values[i])
        xs = [values[i] for i in keep]
        for label, data in result["configurations"].items():
            method = label.split("/")[0]
            weight = label.split("/")[1] if "/" in label else None
            ys = [min(max(data["errors"][i], STABILITY_FLOOR), 180.0) for i in keep]
            axis.plot(
                xs,
                ys,
                marker=MARKERS[method],
                color=COLOURS[method],
                linestyle=STYLES[weight],
                label=label,
                linewidth=1,
                markersize=3,
                alpha=0.8,
            )
            bad = [(x, y) for x, y, i in zip(xs, ys, keep) if not data["valid"][i]]
            if bad:
                axis.scatter(*zip(*bad), marker="x", color="black", s=30, zorder=5)
        axis.axhline(1.0, color="grey", linestyle="--", linewidth=0.8)
        if result.get("required_range"):
            low, high = sorted(result["required_range"])
            axis.axvspan(low, high, color="grey", alpha=0.08)
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_ylim(STABILITY_FLOOR / 3, 400)
        if values[-1] < values[1]:
            axis.invert_xaxis()  # shrinking sweeps: towards degeneracy reads left to right
        axis.set_title(result["sweep"], fontsize=9)
        axis.set_xlabel(result["parameter"], fontsize=8)
        axis.set_ylabel("max error, deg", fontsize=8)
        axis.grid(True, which="major", alpha=0.3)
        axis.tick_params(labelsize=7)
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower right", fontsize=8)
    figure.suptitle(
        "Stability sweeps: error against degeneracy (dashed: 1 deg; shaded: required range; x: invalid output)", fontsize=10
    )
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    pyplot.close(figure)
