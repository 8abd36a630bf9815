"""Build configuration for the compiled kernels; everything else is in pyproject.toml.

The extension is optional: where no C compiler is available the package installs without it
and every kernel runs its numpy twin (tangentbake.kernels.available() says which).
Contraction into fused multiply-adds is turned off so the compiled kernels round the way the
numpy expressions they replace do.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "tangentbake._native",
            sources=[
                "tangentbake/_native.c",
                "tangentbake/_tangents.c",
                "tangentbake/_mikk.c",
                "tangentbake/_validate.c",
                "tangentbake/_fpmath.c",
                "tangentbake/_raycast.c",
                "tangentbake/_bakemap.c",
                "tangentbake/_uvraster.c",
                "tangentbake/_objparse.c",
                "tangentbake/_unwrap.c",
            ],
            depends=["tangentbake/_native.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-math-errno"],
            optional=True,
        )
    ]
)
