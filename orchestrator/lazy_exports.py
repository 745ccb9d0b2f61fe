"""Exports of a package loaded on first use (PEP 562), written once for every package here.

A package ``__init__`` that imports its exports eagerly makes ``import package`` pay for numpy,
fmpy and scipy, and ``python -m orchestrator`` could then not install its stop-signal handlers
before those 1-3 s of imports (`startup_guard`).  With `lazy_exports` the ``__init__`` only
names where each export lives; the module is imported when the name is first looked up.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_exports(
    package: str, defined_in: Mapping[str, str], namespace: dict[str, Any], exported: Iterable[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module-level ``__getattr__`` and ``__dir__`` of ``package``.

    ``defined_in`` maps each export to its submodule (relative name); ``namespace`` is the
    package's ``globals()``, where a loaded export is kept so that the next lookup is a plain
    attribute; ``exported`` is its ``__all__``.  Any other name raises AttributeError, which
    is also how ``from package import submodule`` falls back to importing the submodule.
    """
    names = tuple(exported)

    def get_export(name: str) -> Any:
        module = defined_in.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        namespace[name] = value
        return value

    def list_names() -> list[str]:
        return sorted({*namespace, *names})

    return get_export, list_names
