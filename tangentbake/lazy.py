"""Package attributes imported on first use: the one implementation of every package's lazy API.

Building the command line imports each command's package (for --help), and batch's worker
processes import tangentbake.batch for its worker alone; neither may pay for numpy, scipy or the
mesh libraries. So a package's public names are loaded by the module ``__getattr__`` this
module makes, the first time one is used, and kept in the package's namespace from then on.
"""

from __future__ import annotations

import importlib


def exports(package: str, names: dict[str, str]):
    """A module ``__getattr__`` for ``package`` (its ``__name__``): ``names`` maps each public
    name to the module that defines it, relative to the package (``".run"``) or absolute, with
    ``":"`` alone meaning the module itself is the value (``{"errors": ".errors:"}``)."""
    namespace = importlib.import_module(package).__dict__

    def __getattr__(name):
        target = names.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module_name, _, attribute = target.partition(":")
        module = importlib.import_module(module_name, package)
        value = module if target.endswith(":") else getattr(module, attribute or name)
        namespace[name] = value
        return value

    return __getattr__
