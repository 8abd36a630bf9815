"""The one place that chooses between the compiled kernels (the extension built from the C files
of tangentbake/ that _native.h lists, one per stage, with the modules each serves) and their numpy
twins.

Every kernel with a compiled version is written twice with the same signature: the numpy version
beside the code that uses it (fpmath.py, tangents/triangle.py, vertex.py, mikktspace.py,
contract.py, gltf/repair.py, validate/green.py, validate/normalmap.py, bakemap/raycast.py,
bakemap/shade.py, uvraster.py, ingest/obj_plain.py, ingest/unwrap.py) and the compiled one in fpmath.py,
tangents/native.py, validate/native.py or beside its twin (bakemap/, uvraster.py, ingest/obj_plain.py,
ingest/unwrap.py), which only moves arrays into and out of the C code. ``@twin(compiled)`` on the numpy version makes the
one function callers use; it runs the compiled version when ``available()`` (the extension was
built, which ``pip install`` does wherever a C compiler is present, and TANGENTBAKE_NATIVE=0 does
not turn it off; read at every call, so a test can switch it) and the numpy one otherwise. Both give the same bits
(tests/test_native.py and tests/test_fpmath.py hold every registered pair to that).

The C code holds no tuned number of its own: every epsilon and every coefficient (fpmath's atan
table, triangle.py's degeneracy epsilons, mikktspace's FLT_MIN) is an argument its Python caller
passes, so each has one definition, in Python.
"""

from __future__ import annotations

import functools
import os

try:
    from . import _native
except ImportError:  # installed without a C compiler
    _native = None

# name -> the callable twin, for the tests that hold every pair to bit equality
TWINS: dict = {}


def available() -> bool:
    """True when the compiled kernels are built and not turned off by TANGENTBAKE_NATIVE=0."""
    return _native is not None and os.environ.get("TANGENTBAKE_NATIVE", "1") != "0"


def native():
    """The compiled module (for the wrappers that call it), or None where it is not built."""
    return _native


def twin(compiled, *, when=None):
    """Decorate the numpy version of a kernel: the result calls ``compiled`` (same signature)
    where the compiled kernels are available and ``when(*args, **kwargs)`` (if given) agrees,
    else the numpy version. Both stay reachable as ``.numpy`` and ``.compiled``."""

    def decorate(numpy_version):
        @functools.wraps(numpy_version)
        def kernel(*args, **kwargs):
            if available() and (when is None or when(*args, **kwargs)):
                return compiled(*args, **kwargs)
            return numpy_version(*args, **kwargs)

        kernel.numpy = numpy_version
        kernel.compiled = compiled
        TWINS[f"{numpy_version.__module__}.{numpy_version.__qualname__}"] = kernel
        return kernel

    return decorate
