"""The switch between the compiled kernels and their numpy twins (tangentbake/kernels.py): these
hold with or without the compiled extension, so CI's pass without it runs them too."""

from __future__ import annotations

import pytest
from test_native import TWINS

from tangentbake import fpmath, kernels, uvraster
from tangentbake.bakemap import raycast, shade
from tangentbake.ingest import obj_plain
from tangentbake.ingest.unwrap import (
    _axis_orders,
    _chart_vertices,
    _edge_components,
    _has_opposite,
    _split_parts,
    _triangle_areas,
    _union_planarity,
    _vertex_keys,
)
from tangentbake.tangents import native
from tangentbake.validate import native as validate_native


def test_every_compiled_kernel_has_a_numpy_twin_with_its_signature():
    import inspect

    assert kernels.TWINS == TWINS
    for name, kernel in TWINS.items():
        numpy_parameters = list(inspect.signature(kernel.numpy).parameters)
        assert list(inspect.signature(kernel.compiled).parameters) == numpy_parameters, name
    # every compiled wrapper in native.py is one of them (none called around the switch)
    import types

    wrappers = {
        value
        for module in (native, validate_native)
        for name, value in vars(module).items()
        if isinstance(value, types.FunctionType) and value.__module__ == module.__name__ and not name.startswith("_")
    }
    beside = {
        fpmath.atan2.compiled,
        fpmath.acos.compiled,
        raycast.cast.compiled,
        raycast.partition.compiled,
        shade.shade.compiled,
        shade.shade_into.compiled,
        obj_plain.scan_indexed.compiled,
        uvraster._texels.compiled,
        _axis_orders.compiled,
        _split_parts.compiled,
        _union_planarity.compiled,
        _edge_components.compiled,
        _vertex_keys.compiled,
        _has_opposite.compiled,
        _chart_vertices.compiled,
        _triangle_areas.compiled,
    }  # beside their numpy versions
    assert wrappers == {kernel.compiled for kernel in TWINS.values()} - beside
    # nothing else decides: no module but kernels.py reads the switch or imports _native itself
    from pathlib import Path

    package = Path(kernels.__file__).parent
    for path in package.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        if path.name != "kernels.py":
            assert 'TANGENTBAKE_NATIVE"' not in text and "import _native" not in text, path
            assert "native.available()" not in text and "kernels.available()" not in text, path


@pytest.mark.native  # with no extension both calls are the numpy version
def test_the_switch_is_read_at_every_call(monkeypatch):
    calls = []
    kernel = kernels.twin(lambda x: calls.append("compiled") or x)(lambda x: calls.append("numpy") or x)
    try:
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
        kernel(1)
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
        kernel(2)
    finally:
        del kernels.TWINS[next(name for name, value in kernels.TWINS.items() if value is kernel)]
    assert calls == ["numpy", "compiled"]


def test_the_extension_is_there_exactly_where_the_install_built_it():
    # CI installs once with a C compiler (the extension must be built: a silent build failure
    # would leave the slower version in use unnoticed) and once without one (the package must
    # work without it). TANGENTBAKE_EXPECT_EXTENSION, set by .ci/run, says which install this is.
    import os

    expected = os.environ.get("TANGENTBAKE_EXPECT_EXTENSION", "1") != "0"
    assert (kernels.native() is not None) == expected
    assert kernels.available() == (expected and os.environ.get("TANGENTBAKE_NATIVE", "1") != "0")
