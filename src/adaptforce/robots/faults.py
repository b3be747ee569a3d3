"""Fault injection: a robot wrapper that breaks readings, timing or the link on request. TEST ONLY.

:class:`FaultyRobot` implements the robot protocol (:mod:`.protocol`) around any backend and
passes every call through, until it is told to make one fault happen (:meth:`FaultyRobot.inject`).
It changes nothing in the library: the real control loop and safety layer see a robot that
misbehaves, as a failing sensor, a busy computer or a pulled cable would make it misbehave. The
fault campaign (``benchmarks/fault_campaign.py``) drives it.

Faults (:data:`INJECTABLE`), each armed for the next call that it concerns
---------------------------------------------------------------------------
``nan``
    The next ``periods`` readings carry a NaN in ``variant`` (``force``, ``position`` or
    ``time``): a failed sensor or a corrupted packet.
``stale``
    The next reading is taken, then returned again for ``periods`` more reads (same ``time_s``,
    same sample): a data stream that stopped updating.
``spike``
    The next ``periods`` readings report a force of ``value`` N: an electrical spike.
``disconnect``
    The link is lost in the next ``variant`` call (``read``, ``command`` or ``wait``): that call
    and every later one raise :class:`~adaptforce.errors.RobotError` until :meth:`reconnect`;
    :meth:`stop` after the loss does nothing (no driver call, as the real backends do). At the
    loss the wrapped robot is stopped, standing for the arm controller's own reaction to a client
    that vanished (UR's and Franka's controllers halt the arm).
``overrun``
    The next :meth:`wait` returns ``value`` s late. On a backend that knows its ground truth (the
    simulator, which does not run in real time) the physics runs on for that long with the last
    command held; on any other backend the wrapper sleeps.
``clock``
    Time goes backwards: the next reading is ``value`` s earlier than the previous one returned.
    ``variant`` ``glitch``: that one reading only; ``step``: every later reading keeps the offset
    (a clock that was reset), until :meth:`clear`.

Every successful read is recorded (:attr:`FaultyRobot.true_time_s`, the wrapped robot's own
time, and :attr:`FaultyRobot.wall_s`); :attr:`FaultyRobot.before_read` is called with the index of
each read about to be made, so that a scheduler can inject at a chosen period. On a backend with
ground truth the true force is sampled after every simulated period (also those an overrun
hides from the loop): :attr:`FaultyRobot.true_force_max_N`, :attr:`FaultyRobot.true_force_over`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from ..errors import RobotError
from .protocol import GroundTruth, HasGroundTruth, Observation, Robot

#: The faults :meth:`FaultyRobot.inject` can make happen.
INJECTABLE = ("nan", "stale", "spike", "disconnect", "overrun", "clock")
#: Variants per fault (the first is the default).
VARIANTS: dict[str, tuple[str, ...]] = {
    "nan": ("force", "position", "time"),
    "stale": ("",),
    "spike": ("",),
    "disconnect": ("read", "command", "wait"),
    "overrun": ("",),
    "clock": ("glitch", "step"),
}


@dataclass(frozen=True)
class FaultSpec:
    """One fault to inject.

    Attributes
    ----------
    kind : str
        One of :data:`INJECTABLE`.
    variant : str
        See :data:`VARIANTS` (empty: the default variant).
    periods : int
        Readings affected (``nan``, ``spike``) or repeats of the held reading (``stale``).
    value : float
        Force [N] of a ``spike``, extra time [s] of an ``overrun``, shift back [s] of a ``clock``
        fault.
    """

    kind: str
    variant: str = ""
    periods: int = 1
    value: float = math.nan

    def __post_init__(self) -> None:
        if self.kind not in INJECTABLE:
            raise ValueError(f"unknown fault kind {self.kind!r} (one of {', '.join(INJECTABLE)})")
        allowed = VARIANTS[self.kind]
        if self.variant and self.variant not in allowed:
            raise ValueError(f"{self.kind}: unknown variant {self.variant!r} (one of {', '.join(allowed)})")
        if self.periods < 1:
            raise ValueError(f"{self.kind}: periods must be >= 1, got {self.periods}")
        if self.kind in ("spike", "overrun", "clock") and not (math.isfinite(self.value) and self.value > 0.0):
            raise ValueError(f"{self.kind}: value must be finite and > 0, got {self.value!r}")

    @property
    def resolved_variant(self) -> str:
        """The variant, or the kind's default."""
        return self.variant or VARIANTS[self.kind][0]


class FaultyRobot:
    """A robot protocol wrapper that injects faults on request (see the module docstring).

    Use :func:`wrap` to get the right class: :class:`FaultyRobotWithTruth` when the wrapped
    robot knows its ground truth (then the control loop runs it as fast as possible, as it runs
    the simulator).

    Parameters
    ----------
    inner : Robot
        The backend to wrap.
    true_force_limit_N : float, optional
        Count the true-force samples above this (ground-truth backends only).
    clock, sleep : callables
        Wall clock [s] and sleep, for tests.
    """

    def __init__(self, inner: Robot, *, true_force_limit_N: float | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        self.inner = inner
        self.true_force_limit_N = true_force_limit_N
        self._clock, self._sleep = clock, sleep
        #: The wrapped robot's own time of every successful read [s].
        self.true_time_s: list[float] = []
        #: Wall-clock time of every successful read [s].
        self.wall_s: list[float] = []
        #: Called with the index of every read about to be made (before it is made).
        self.before_read: Callable[[int], None] | None = None
        #: Largest sampled true force [N] and the samples above ``true_force_limit_N``.
        self.true_force_max_N = -math.inf
        self.true_force_samples = 0
        self.true_force_over = 0
        #: Calls of :meth:`stop` while the link was lost (the loop stopping a robot it cannot reach).
        self.stops_after_loss = 0
        #: Read index at which the link was lost (the index the failing call belongs to), or None.
        self.lost_at: int | None = None
        self._connected = True
        self.clear()

    # -- injection ---------------------------------------------------------------------------

    def clear(self) -> None:
        """Disarm every fault (a clock step's offset included); the link state is kept."""
        self._nan_left = 0
        self._nan_field = ""
        self._spike_left = 0
        self._spike_N = math.nan
        self._stale_armed = 0
        self._hold: Observation | None = None
        self._hold_left = 0
        self._glitch_s = 0.0
        self._step_s = 0.0
        self._clock_offset_s = 0.0
        self._overrun_s = 0.0
        self._lose_in = ""
        self._last_time_s: float | None = None

    def inject(self, spec: FaultSpec) -> None:
        """Arm ``spec`` for the next call it concerns (a read, a command, a wait)."""
        k = spec.kind
        if k == "nan":
            self._nan_left, self._nan_field = spec.periods, spec.resolved_variant
        elif k == "stale":
            self._stale_armed = spec.periods
        elif k == "spike":
            self._spike_left, self._spike_N = spec.periods, spec.value
        elif k == "disconnect":
            self._lose_in = spec.resolved_variant
        elif k == "overrun":
            self._overrun_s = spec.value
        elif spec.resolved_variant == "glitch":
            self._glitch_s = spec.value
        else:
            self._step_s = spec.value

    @property
    def busy(self) -> bool:
        """A fault is armed or still acting."""
        return bool(self._nan_left or self._spike_left or self._stale_armed or self._hold is not None
                    or self._glitch_s or self._step_s or self._overrun_s or self._lose_in)

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def reads(self) -> int:
        """Successful reads so far."""
        return len(self.true_time_s)

    def reconnect(self, inner: Robot | None = None) -> None:
        """Restore the link (optionally to a new backend, e.g. a reconnected one) and disarm all faults."""
        if inner is not None:
            self.inner = inner
        self._connected = True
        self.clear()

    def _lose(self, where: str) -> None:
        self._lose_in = ""
        self._connected = False
        self.lost_at = self.reads - 1 if where in ("command",) else self.reads
        try:
            self.inner.stop()  # the arm controller's own reaction to a client that vanished
        except Exception:  # the link is gone: its own stop may fail too
            pass
        raise RobotError(f"injected fault: connection lost (in {where})")

    def _check_link(self, where: str) -> None:
        if not self._connected:
            raise RobotError(f"injected fault: no connection ({where} after the loss)")
        if self._lose_in == where:
            self._lose(where)

    # -- the robot protocol --------------------------------------------------------------------

    @property
    def period_s(self) -> float:
        return self.inner.period_s

    @property
    def max_speed_m_s(self) -> float:
        return self.inner.max_speed_m_s

    def read(self) -> Observation:
        if self.before_read is not None:
            self.before_read(self.reads)
        self._check_link("read")
        obs = self.inner.read()
        self.true_time_s.append(obs.time_s)
        self.wall_s.append(self._clock())
        out = obs
        if self._hold is not None:
            if self._hold_left > 0:
                self._hold_left -= 1
                return self._hold
            self._hold = None
        t = obs.time_s
        if (self._glitch_s or self._step_s) and self._last_time_s is not None:
            # Earlier than the previous reading returned: time went backwards.
            back = self._last_time_s - (self._glitch_s or self._step_s)
            if self._step_s:
                self._clock_offset_s = t - back
            t = back
            self._glitch_s = self._step_s = 0.0
        elif self._clock_offset_s:
            t -= self._clock_offset_s
        if t != obs.time_s:
            out = Observation(t, obs.position_m, obs.force_N)
        if self._nan_left:
            self._nan_left -= 1
            nan = math.nan
            f = self._nan_field
            out = Observation(nan if f == "time" else out.time_s, nan if f == "position" else out.position_m,
                              nan if f == "force" else out.force_N)
        elif self._spike_left:
            self._spike_left -= 1
            out = Observation(out.time_s, out.position_m, self._spike_N)
        if math.isfinite(t):
            self._last_time_s = t
        if self._stale_armed:
            self._hold, self._hold_left, self._stale_armed = out, self._stale_armed, 0
        return out

    def command_velocity(self, velocity_m_s: float) -> None:
        self._check_link("command")
        self.inner.command_velocity(velocity_m_s)

    def wait(self) -> None:
        self._check_link("wait")
        extra, self._overrun_s = self._overrun_s, 0.0
        if extra > 0.0:
            if isinstance(self.inner, HasGroundTruth):
                # Simulated time: the arm runs on with the last command while the loop is late.
                for _ in range(max(1, round(extra / self.inner.period_s))):
                    self.inner.wait()
                    self._sample_truth()
            else:
                self._sleep(extra)
        self.inner.wait()
        self._sample_truth()

    def zero_force(self) -> None:
        self._check_link("zero_force")
        self.inner.zero_force()

    def stop(self) -> None:
        if not self._connected:
            self.stops_after_loss += 1
            return
        self.inner.stop()

    # -- internals -------------------------------------------------------------------------------

    def _sample_truth(self) -> None:
        if not isinstance(self.inner, HasGroundTruth):
            return
        f = self.inner.ground_truth().force_N
        self.true_force_samples += 1
        if f > self.true_force_max_N:
            self.true_force_max_N = f
        if self.true_force_limit_N is not None and f > self.true_force_limit_N:
            self.true_force_over += 1


class FaultyRobotWithTruth(FaultyRobot):
    """A :class:`FaultyRobot` around a robot that knows its ground truth (the simulator)."""

    def ground_truth(self) -> GroundTruth:
        return self.inner.ground_truth()  # type: ignore[attr-defined]


def wrap(inner: Robot, **kwargs: object) -> FaultyRobot:
    """A fault-injecting wrapper of ``inner``: with ``ground_truth()`` if ``inner`` has it.

    Keyword arguments go to :class:`FaultyRobot`.
    """
    cls = FaultyRobotWithTruth if isinstance(inner, HasGroundTruth) else FaultyRobot
    return cls(inner, **kwargs)  # type: ignore[arg-type]
