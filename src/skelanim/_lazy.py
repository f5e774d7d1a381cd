"""Names of a package imported on first use (PEP 562): ``import skelanim`` and its subpackages load
only the modules a program touches."""
from __future__ import annotations

import sys
from importlib import import_module


def lazy_names(package: str, table: dict, names, subpackages: bool = False):
    """``(__getattr__, __dir__)`` for ``package`` (its ``__name__``): a name of ``table`` (public name
    -> the relative module that defines it, e.g. ``".codec"``) is imported from that module on first
    access and kept in the package's namespace; ``subpackages``: any other identifier is tried as a
    subpackage (``skelanim.runtime``, as after an eager import). ``names``: ``__all__``, listed by
    ``dir()`` before they are imported."""
    def __getattr__(name):
        mod = table.get(name)
        if mod is not None:
            value = getattr(import_module(mod, package), name)
        elif subpackages and name.isidentifier() and not name.startswith("__"):
            try:
                value = import_module("." + name, package)
            except ModuleNotFoundError as e:
                if e.name != f"{package}.{name}":
                    raise
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(names))
    return __getattr__, __dir__
