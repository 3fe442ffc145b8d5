"""Optimisers: each module registers a factory; importing this package loads them all."""

import importlib
import pkgutil

from wfjax.optimizers.base import Optimizer, make, register, registered

for _module in pkgutil.iter_modules(__path__):
    if _module.name != "base":
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["Optimizer", "make", "register", "registered"]
