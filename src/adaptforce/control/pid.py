"""The force PID (paper eq. 1) whose output is a probe velocity (DESIGN.md §3).

    v = Kp·e + Ki·∫e dt − Kd·d f̃/dt,     e = r − f

* Kp [m/(N·s)] is given at every step (it comes from the gain policy), Ki [m/(N·s²)] and
  Kd [m/N] are fixed. With ``integral_time_s`` set instead of Ki, the integral gain follows
  the adaptive Kp: Ki = Kp / T_i, so the PI zero stays put when the gain is scheduled.
* The derivative acts on the low-pass filtered *measurement* f̃, not on the error: a step
  in the reference gives no derivative kick, and sensor noise is not differentiated raw.
* Anti-windup: the integral is frozen while the output is saturated in the direction the
  error pushes it (conditional integration), and its contribution is bounded by
  ``integral_limit_m_s``.
* The output is clamped to ±``output_limit_m_s``.

``reset()`` clears the integral and the derivative filter; the hybrid controller calls it on
every mode transition (paper §II-E).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PIDGains:
    """The fixed parts of the PID.

    Attributes
    ----------
    ki_m_per_N_s2 : float
        Integral gain Ki [m/(N·s²)] (ignored when ``integral_time_s`` is set).
    integral_time_s : float or None
        T_i [s]: Ki = Kp/T_i, following the scheduled Kp. ``None``: use Ki.
    kd_m_per_N : float
        Derivative gain Kd [m/N] on the filtered measurement.
    derivative_filter_s : float
        Time constant of the measurement low-pass filter for the derivative [s].
    output_limit_m_s : float
        Largest |v| [m/s].
    integral_limit_m_s : float
        Largest |integral contribution| [m/s].
    integral_band_N : float
        Integrate only while |e| ≤ this [N]: the integral removes the slow residual error
        near the reference (relaxation, surface motion) without winding up during the rise,
        where it would only add overshoot.
    """

    ki_m_per_N_s2: float = 0.0
    integral_time_s: float | None = None
    kd_m_per_N: float = 0.0
    derivative_filter_s: float = 0.02
    output_limit_m_s: float = 0.05
    integral_limit_m_s: float = 0.005
    integral_band_N: float = math.inf

    def __post_init__(self) -> None:
        if self.ki_m_per_N_s2 < 0 or self.kd_m_per_N < 0:
            raise ValueError("Ki and Kd must be >= 0")
        if self.integral_time_s is not None and not self.integral_time_s > 0:
            raise ValueError(f"integral_time_s must be > 0, got {self.integral_time_s}")
        if self.derivative_filter_s < 0:
            raise ValueError("derivative_filter_s must be >= 0")
        if not self.output_limit_m_s > 0 or self.integral_limit_m_s < 0:
            raise ValueError("output_limit_m_s must be > 0 and integral_limit_m_s >= 0")


class PID:
    """The velocity-output force PID; one instance per controller, state inside.

    Parameters
    ----------
    gains : PIDGains
    """

    __slots__ = ("_dfilt", "_have_meas", "_integral", "_last_i", "_last_p", "gains")

    def __init__(self, gains: PIDGains | None = None) -> None:
        self.gains = gains or PIDGains()
        self.reset()

    def reset(self) -> None:
        """Clear the integral and the derivative filter (every mode transition)."""
        self._integral = 0.0  # ∫e dt [N·s]
        self._dfilt = 0.0  # filtered measurement [N]
        self._have_meas = False
        self._last_p = 0.0
        self._last_i = 0.0

    @property
    def integral_N_s(self) -> float:
        """The accumulated ∫e dt [N·s]."""
        return self._integral

    @property
    def last_terms_m_s(self) -> tuple[float, float]:
        """The proportional and integral contributions of the last step [m/s]."""
        return self._last_p, self._last_i

    def step(self, reference_N: float, measurement_N: float, kp: float, dt_s: float,
             proportional_error_N: float | None = None) -> float:
        """One period: the velocity command [m/s] for error ``reference − measurement``.

        Parameters
        ----------
        reference_N, measurement_N : float
            Reference and measured force [N].
        kp : float
            Proportional gain for this period [m/(N·s)].
        dt_s : float
            Measured period [s] (> 0).
        proportional_error_N : float, optional
            The error the P term acts on [N] (default ``reference − measurement``), such as a
            Smith predictor's predicted error. The integral and its band always use the measured one.
        """
        g = self.gains
        e = reference_N - measurement_N
        ki = kp / g.integral_time_s if g.integral_time_s is not None else g.ki_m_per_N_s2
        # Derivative on the filtered measurement.
        d_term = 0.0
        if g.kd_m_per_N > 0.0:
            if not self._have_meas:
                self._dfilt = measurement_N
                self._have_meas = True
                dmeas = 0.0
            else:
                a = dt_s / (g.derivative_filter_s + dt_s) if g.derivative_filter_s > 0 else 1.0
                new = self._dfilt + a * (measurement_N - self._dfilt)
                dmeas = (new - self._dfilt) / dt_s
                self._dfilt = new
            d_term = -g.kd_m_per_N * dmeas
        p_term = kp * (e if proportional_error_N is None else proportional_error_N)
        lim = g.output_limit_m_s
        ilim = g.integral_limit_m_s
        if ki > 0.0 and -g.integral_band_N <= e <= g.integral_band_N:
            # Conditional integration: integrate only if the output is not saturated in
            # the direction this error would push it further.
            trial = self._integral + e * dt_s
            i_term = ki * trial
            if i_term > ilim:
                i_term = ilim
                trial = ilim / ki
            elif i_term < -ilim:
                i_term = -ilim
                trial = -ilim / ki
            u = p_term + i_term + d_term
            if (u > lim and e > 0.0) or (u < -lim and e < 0.0):
                i_term = ki * self._integral  # freeze
            else:
                self._integral = trial
        else:
            i_term = ki * self._integral
        # A held integral meets a Ki that follows a scheduled Kp: the bound on the integral's
        # contribution must hold whatever Ki is now, not only when the integral last grew.
        if i_term > ilim:
            i_term = ilim
        elif i_term < -ilim:
            i_term = -ilim
        u = p_term + i_term + d_term
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        elif u != u:  # NaN gain or input: propagate, the safety layer acts on it
            u = math.nan
        self._last_p, self._last_i = p_term, i_term
        return u
