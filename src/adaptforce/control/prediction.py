"""The delay state: how much depth the probe will still add to what the force reading shows.

A position-controlled arm realises a velocity command only after ``command_delay_steps``
periods and then through a first-order tracking lag τ; the force sensor reports the force of
``sensor_delay_steps`` periods ago. So at any period some motion is *in flight*: already
commanded (or already made) but not yet in the force reading. A controller that ignores it
keeps pushing while the force it has caused is still on its way — the reason the improved
preset caps its gain by the latency.

:class:`MotionPredictor` keeps that in-flight depth, ``pending_m``, as the sum of

* the motion the arm made since the force reading was taken: the measured position now minus
  the measured position ``sensor_delay_steps`` periods ago, and
* the commanded motion not yet realised, from an internal model of the arm: the displacements
  still in the command-delay queue, plus the lag's residual (target − modelled position).

The force once all of it has arrived is :func:`predicted_force_N` (a Smith predictor on force):
the detector's stiffness law integrated over the depth in flight. The arm model is linear and
knows no speed limit: a command above the limit makes it over-predict, which errs on the side of
braking early.
"""

from __future__ import annotations

import math
from collections import deque


def predicted_force_N(force_N: float, stiffness_N_m: float, pending_m: float, offset_N: float) -> float:
    """The force [N] once the depth in flight has arrived, on the law s = β·(f + f₀).

    Integrating ds/df = β from the measured force f with the estimate ŝ = β·(f + f₀) gives
    ``f_pred = f + (f + f₀)·(exp(ŝ·pending/(f + f₀)) − 1)``: exact on exponential tissue, and the
    tangent line f + ŝ·pending for a large f₀ (linear tissue). The exponent is bounded at 5 (a
    wildly wrong estimate must not overflow). A negative measured force counts as 0.

    Parameters
    ----------
    force_N : float
        Measured force f [N].
    stiffness_N_m : float
        Stiffness estimate ŝ at f [N/m].
    pending_m : float
        Depth in flight [m] (+ into the tissue).
    offset_N : float
        f₀ [N], > 0.
    """
    a = (force_N if force_N > 0.0 else 0.0) + offset_N
    u = stiffness_N_m * pending_m / a
    return force_N + a * (math.exp(u if u < 5.0 else 5.0) - 1.0)


class MotionPredictor:
    """In-flight probe depth [m] from the commands sent and the positions read.

    Parameters
    ----------
    period_s : float
        Nominal control period T [s] (> 0).
    command_delay_steps : int
        Periods between a command and its effect (≥ 0).
    sensor_delay_steps : int
        Periods between a contact force and its reading (≥ 0).
    tracking_time_constant_s : float
        First-order lag τ of the arm's position tracking [s] (0 = none).
    """

    __slots__ = ("_T", "_decay", "_lag_residual_m", "_n_c", "_positions", "_queue", "_queued_m")

    def __init__(self, period_s: float, command_delay_steps: int, sensor_delay_steps: int,
                 tracking_time_constant_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        if command_delay_steps < 0 or sensor_delay_steps < 0:
            raise ValueError("delays must be >= 0 periods")
        if not tracking_time_constant_s >= 0:
            raise ValueError(f"tracking_time_constant_s must be >= 0, got {tracking_time_constant_s!r}")
        self._T = float(period_s)
        self._n_c = int(command_delay_steps)
        # Share of the lag residual still left after one period (exact for a first-order lag
        # under a step target; the simulator's substeps differ from it by < 1 % of the residual).
        tau = float(tracking_time_constant_s)
        self._decay = math.exp(-self._T / tau) if tau > 0 else 0.0
        self._positions: deque[float] = deque(maxlen=int(sensor_delay_steps) + 1)
        self._queue: deque[float] = deque()
        self.reset()

    def reset(self) -> None:
        """Nothing in flight, no position history (a fresh press). Mode changes keep the state:
        every command, approach and retract included, goes through :meth:`command`."""
        self._positions.clear()
        self._queue.clear()
        self._queue.extend([0.0] * self._n_c)
        self._queued_m = 0.0
        self._lag_residual_m = 0.0

    def observe(self, position_m: float) -> float:
        """Record this period's measured position and return the in-flight depth [m].

        Call once per period, before the command of the period is known.
        """
        pos = self._positions
        pos.append(position_m)
        moved = position_m - pos[0]  # made since the (delayed) force reading was taken
        return moved + self._queued_m + self._lag_residual_m

    def command(self, velocity_m_s: float) -> None:
        """Record this period's velocity command [m/s] (after :meth:`observe`)."""
        step = velocity_m_s * self._T
        if not math.isfinite(step):
            step = 0.0  # a non-finite command is the safety layer's business, not the model's
        if self._n_c:
            self._queue.append(step)
            self._queued_m += step
            step = self._queue.popleft()
            self._queued_m -= step
        # The lag's residual gains this period's released displacement and decays by one period.
        self._lag_residual_m = (self._lag_residual_m + step) * self._decay
