"""Optimisers: each module registers itself (its section, factory and params); importing this
package loads them all."""

import importlib
import pkgutil

from wfjax.optimizers.base import Optimizer, make, params, register, registered, sections, stages

for _module in pkgutil.iter_modules(__path__):
    if _module.name not in ("base", "encoding"):
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["Optimizer", "make", "params", "register", "registered", "sections", "stages"]
