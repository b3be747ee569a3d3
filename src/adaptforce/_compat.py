"""Old import paths of names that moved up a floor.

When a name moves to a higher layer (for example a function that draws moves from the math
into :mod:`adaptforce.pipeline`), its old module cannot import it back without running an
import uphill. The old module instead installs a module-level ``__getattr__`` made by
:func:`moved_names`, which imports the name from its new home on first use. This keeps users'
``from adaptforce.value_iteration import solve_and_save`` working while the import graph stays
one-way; ``tests/unit/test_import_graph.py`` reads every ``moved_names`` table and checks that
each entry resolves to the same object at both paths.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def moved_names(module: str, table: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that serves ``table``'s names from their new modules.

    Parameters
    ----------
    module : str
        The old module's ``__name__`` (for the error message).
    table : mapping of str to str
        Name → the absolute module it now lives in, for example
        ``{"solve_and_save": "adaptforce.pipeline.solve"}``.
    """
    moved = dict(table)

    def __getattr__(name: str) -> Any:
        target = moved.get(name)
        if target is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        return getattr(importlib.import_module(target), name)

    return __getattr__
