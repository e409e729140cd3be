"""The candidate causes, one module per family; each module's ``CAUSES`` are registered in
:data:`sysid.discrepancy.catalog.CATALOG` (every module of this package is found by itself,
see :func:`discover`). What an entry holds: :mod:`.spec`."""

from __future__ import annotations

import importlib
import pkgutil

from sysid.discrepancy.causes.spec import Cause


def discover() -> tuple[Cause, ...]:
    """Every module's ``CAUSES``, in their ``order``."""
    found: list[Cause] = []
    for info in pkgutil.iter_modules(__path__):
        if info.name == "spec":
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        found.extend(getattr(mod, "CAUSES", ()))
    return tuple(sorted(found, key=lambda c: (c.order, c.name)))
