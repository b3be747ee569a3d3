"""Job budgets: estimate a long or large job before it starts, and refuse it above a limit.

A command whose size the user sets (a solve grid, an evaluation's seeds, a run's duration, the
epochs of a training) first makes an :class:`Estimate` of its wall time and memory, then calls
:meth:`Estimate.check`. Above :data:`DEFAULT_BUDGET` it raises an
:class:`~adaptforce.errors.InputError` that gives the estimate and the option that allows the
job (``--allow-large``), before any work is done.

The estimates are deliberately rough (a documented cost per unit of work, measured on a
two-core laptop-class machine): they are there to tell ten seconds from ten hours and a
megabyte from a terabyte, not to predict to the minute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InputError

__all__ = ["DEFAULT_BUDGET", "Budget", "Estimate", "format_bytes", "format_duration"]

ALLOW_OPTION = "--allow-large"


@dataclass(frozen=True)
class Budget:
    """The largest job that runs without being asked for.

    Attributes
    ----------
    max_wall_s : float
        Estimated wall time [s] (default 2 h).
    max_memory_bytes : float
        Estimated peak memory [bytes] (default 4 GiB).
    """

    max_wall_s: float = 2 * 3600.0
    max_memory_bytes: float = 4 * 2.0**30


DEFAULT_BUDGET = Budget()


def format_duration(seconds: float) -> str:
    """``seconds`` in the largest sensible unit: ``"40 s"``, ``"12 min"``, ``"3.2 h"``, ``"41 days"``."""
    if not math.isfinite(seconds):
        return "forever"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:,.0f} days"


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units: ``"12 MiB"``, ``"3.1 GiB"``."""
    if not math.isfinite(n):
        return "unbounded"
    for unit, size in (("TiB", 2.0**40), ("GiB", 2.0**30), ("MiB", 2.0**20), ("KiB", 2.0**10)):
        if n >= size:
            return f"{n / size:,.1f} {unit}"
    return f"{n:.0f} B"


@dataclass(frozen=True)
class Estimate:
    """A job's estimated size, before it runs.

    Attributes
    ----------
    what : str
        The job in words, with its size (``"3 zones × 4 references on a 1001 × 1000 grid"``).
    wall_s : float
        Estimated wall time [s] (an upper estimate where the job may stop early).
    memory_bytes : float
        Estimated peak memory of the job's own arrays [bytes].
    fix : str
        How to make it smaller, for the message (``"fewer seeds"``).
    """

    what: str
    wall_s: float
    memory_bytes: float = 0.0
    fix: str = ""

    def describe(self) -> str:
        """``"<what>: about 3.2 h and 1.2 GiB"``."""
        mem = f" and {format_bytes(self.memory_bytes)}" if self.memory_bytes > 0 else ""
        return f"{self.what}: about {format_duration(self.wall_s)}{mem}"

    def check(self, *, allow: bool = False, budget: Budget = DEFAULT_BUDGET, option: str = ALLOW_OPTION) -> None:
        """Raise InputError if the job is above ``budget`` and not allowed.

        Parameters
        ----------
        allow : bool
            The user asked for a large job (``--allow-large``): only the memory limit of the
            machine can stop it then, not this check.
        budget : Budget
        option : str
            The option that allows the job, named in the message.

        Raises
        ------
        InputError
            With the estimate, the limit, and how to run it anyway or make it smaller.
        """
        over = []
        if not self.wall_s <= budget.max_wall_s:
            over.append(f"{format_duration(budget.max_wall_s)} of wall time")
        if not self.memory_bytes <= budget.max_memory_bytes:
            over.append(f"{format_bytes(budget.max_memory_bytes)} of memory")
        if not over or allow:
            return
        smaller = f" or ask for less ({self.fix})" if self.fix else ""
        raise InputError(f"{self.describe()}, above the limit of {' and '.join(over)}; "
                         f"pass {option} to run it anyway{smaller}")
