"""Closed-loop training of the learned loop gain: a batched JAX model of the regulate phase.

The learned controller is the improved :class:`~adaptforce.control.HybridController` with
error prediction (its P term on r − f_pred, f_pred the force once the depth in flight has
arrived) whose per-period loop gain ``g = Kp·ŝ·T`` comes from a small network
(:mod:`adaptforce.adaptation.learned_gain`). This module trains that network on the closed loop
itself: many simulated presses at once, the policy inside, the cost on the true force and the
goals' own metrics (settling time over the physical limit, overshoot, steady-state error),
optimised by evolution strategies (:func:`train_closed_loop`; why not backpropagation through
time: :class:`ClosedLoopConfig`).

The model (:func:`rollout`) reproduces the controller and :class:`~adaptforce.robots.sim.SimulatedArm`
period by period, from just above the surface through contact to the end of the press:

* **arm**: the commanded velocity (× the world's actual-to-commanded speed ratio) integrated
  into a target that waits ``n_c`` periods in a queue, then a first-order lag τ with the speed
  limit, in the simulator's substeps;
* **tissue**: exponential ``a·exp(−b·x) + c`` or power ``f₂₀·(x/x₂₀)ⁿ`` elastic law, Fung
  relaxation (two Prony terms, exact for a piecewise-linear elastic force), unilateral
  contact, sinusoidal surface motion (breathing);
* **sensor**: ``n_s`` periods of delay, white noise, the tare offset;
* **controller**: the mode switch APPROACH → REGULATE at ``f_min_N`` (and back on lost
  contact), the exponential stiffness detector (:class:`~adaptforce.control.stiffness.ExponentialStiffness`,
  the same recursion), the prediction (``pending_m`` as :class:`~adaptforce.control.prediction.MotionPredictor`
  computes it from the nominal delay and lag, and :func:`~adaptforce.control.prediction.predicted_force_N`),
  the safety bound ``Kp·ŝ_upper·T ≤ prediction_gain_limit``, and the PI
  with the banded, bounded integral ``Ki = Kp/T_i``.

The controller knows the scenario's *nominal* delays, lag and noise; each training world's
true ones may differ from them (:class:`WorldRanges`). ``tests/unit/adaptation/test_closed_loop.py``
checks the model against the real controller and simulator on the same worlds and seeds.

JAX is imported inside the functions that need it; the serving side (:mod:`.learned_gain`)
never imports it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..config import RobotConfig, SensorConfig, ZoneConfig, to_dict
from ..control.config import INTEGRAL_TIME_PER_LATENCY, ControllerConfig, estimate_loop_latency_s
from ..errors import InputError
from ..progress import ProgressFn, no_progress
from .learned_gain import BAND_ABS_N, BAND_REL, LEARNED_FEATURES, N_LEARNED_FEATURES, LearnedGainPolicy

#: Longest delay (command or sensor) the model's delay lines hold [periods].
MAX_DELAY_STEPS = 4
#: Prony terms per world (the simulator takes any number; training worlds draw up to two).
N_PRONY = 2
_SUBSTEPS = 4  # physics substeps per period, as SimulatedArm's default
#: A press is settled when its final in-band stretch lasts this long [s] (evaluation.metrics.SETTLE_DWELL_S).
SETTLE_DWELL_S = 1.0
_EXP_CLIP = 80.0  # float32 exp overflows near 88: a probe far past any tissue stays finite


# ------------------------------------------------------------------------------------------
# The world distribution and the controller being modelled
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WorldRanges:
    """The distribution of training worlds (all uniform unless said log-uniform).

    Broad on purpose: from very soft to bony tissue, benign to badly modelled robots. The
    controller's nominal model (delays, lag, noise) is the scenario's; the true world may
    differ from it, as a real arm differs from its data sheet.
    """

    reference_N: tuple[float, float] = (5.0, 20.0)
    exponential_share: float = 0.7  # the rest follow a power law
    exp_rate_per_m: tuple[float, float] = (80.0, 450.0)  # −b, log-uniform
    exp_amplitude_N: tuple[float, float] = (0.3, 4.0)  # a (c = −a), log-uniform
    power_exponent: tuple[float, float] = (1.2, 2.5)
    depth_at_20N_m: tuple[float, float] = (0.003, 0.025)  # both laws: depth of 20 N
    relaxation_total: tuple[float, float] = (0.0, 0.45)  # Σ g_i
    relaxation_tau_s: tuple[float, float] = (0.1, 3.0)  # log-uniform
    delay_steps: tuple[int, int] = (0, 3)  # command and sensor delay, each, inclusive
    nominal_delay_error_share: float = 0.25  # worlds whose nominal delays are off by one period
    lag_s: tuple[float, float] = (0.005, 0.06)  # log-uniform
    nominal_lag_ratio: tuple[float, float] = (0.7, 1.4)  # nominal / true, in half the worlds
    speed_ratio: tuple[float, float] = (0.75, 1.35)  # actual / commanded speed
    unit_speed_ratio_share: float = 0.3  # worlds that track their commands exactly
    noise_std_N: tuple[float, float] = (0.0, 0.4)
    breathing_share: float = 0.5  # the rest move at most 0.3 mm
    breathing_amplitude_m: tuple[float, float] = (0.0, 0.002)
    breathing_frequency_Hz: tuple[float, float] = (0.1, 0.5)
    max_speed_m_s: tuple[float, float] = (0.035, 0.07)
    period_s: float = 0.01

    def __post_init__(self) -> None:
        lo, hi = self.delay_steps
        if not 0 <= lo <= hi < MAX_DELAY_STEPS:
            raise InputError(f"delay_steps must satisfy 0 <= lo <= hi < {MAX_DELAY_STEPS}, got {self.delay_steps}")
        if not self.reference_N[0] > 0.0:
            raise InputError("reference_N must be > 0")


@dataclass(frozen=True)
class ControllerConstants:
    """The parts of a :class:`~adaptforce.control.ControllerConfig` the model reproduces.

    Not modelled: the safety layer's retracts (force gate, depth, speed faults: the cost
    penalises what would trigger them), a derivative term, an integral time other than
    5·T_d, a controller speed limit below the robot's, and detectors other than the exponential
    one (:meth:`from_config` refuses those it can see).
    """

    f_min_N: float = 0.5
    contact_lost_N: float = 0.2
    contact_lost_s: float = 0.05  # ModeConfig.contact_lost_s
    approach_speed_m_s: float = 0.01
    integral_band_N: float = 1.0
    integral_limit_m_s: float = 0.005
    integral_time_per_latency: float = INTEGRAL_TIME_PER_LATENCY
    detector_offset_N: float = 1.0
    detector_memory_m: float = 2e-3  # the exponential detector's: 4 × detector_memory_m
    detector_prior_weight_m2: float = 1e-8
    detector_min_force_N: float = 0.5
    stiffness_min_N_m: float = 50.0
    stiffness_max_N_m: float = 50_000.0
    initial_stiffness_N_m: float = 1_000.0
    stiffness_confidence: float = 1.0
    prediction_gain_limit: float = 1.0

    @classmethod
    def from_config(cls, cfg: ControllerConfig) -> ControllerConstants:
        """The constants of a controller configuration (the exponential detector's memory is 4×)."""
        if cfg.detector != "exponential":
            raise InputError(f"the closed-loop model reproduces the exponential detector, not {cfg.detector!r}")
        ti, td = cfg.integral_time_s, cfg.loop_latency_s
        if ti is not None and td is not None and abs(ti - INTEGRAL_TIME_PER_LATENCY * td) > 1e-9 * td:
            raise InputError(f"the closed-loop model sets T_i = {INTEGRAL_TIME_PER_LATENCY:g}·T_d per world; "
                             f"integral_time_s = {ti:g} s is not that")
        if cfg.kd_m_per_N > 0.0:
            raise InputError("the closed-loop model has no derivative term (kd_m_per_N must be 0)")
        return cls(
            f_min_N=cfg.f_min_N, contact_lost_N=cfg.contact_lost_N,
            approach_speed_m_s=cfg.approach_speed_m_s, integral_band_N=cfg.integral_band_N,
            integral_limit_m_s=cfg.integral_limit_m_s,
            detector_offset_N=cfg.stiffening_offset_N, detector_memory_m=4.0 * cfg.detector_memory_m,
            detector_min_force_N=cfg.detector_min_force_N, stiffness_min_N_m=cfg.stiffness_min_N_m,
            stiffness_max_N_m=cfg.stiffness_max_N_m, initial_stiffness_N_m=cfg.initial_stiffness_N_m,
            stiffness_confidence=cfg.stiffness_confidence,
            prediction_gain_limit=float(getattr(cfg, "prediction_gain_limit", 1.0)),
        )


# ------------------------------------------------------------------------------------------
# Worlds
# ------------------------------------------------------------------------------------------


@dataclass
class Worlds:
    """A batch of simulated presses: one entry per world in every array (shape (n,)).

    Exponential worlds use ``a_N, b_per_m, c_N``; power-law worlds ``power_force_N``,
    ``power_depth_m`` and ``power_exponent`` (``f_e = power_force_N·(x/power_depth_m)ⁿ``).
    ``*_nominal`` fields are what the controller is told; the others are the truth.
    """

    reference_N: NDArray[np.float64]
    law: NDArray[np.float64]  # 0 exponential, 1 power
    a_N: NDArray[np.float64]
    b_per_m: NDArray[np.float64]
    c_N: NDArray[np.float64]
    power_force_N: NDArray[np.float64]
    power_depth_m: NDArray[np.float64]
    power_exponent: NDArray[np.float64]
    prony_g: NDArray[np.float64]  # (n, N_PRONY)
    prony_tau_s: NDArray[np.float64]  # (n, N_PRONY)
    command_delay_steps: NDArray[np.float64]
    sensor_delay_steps: NDArray[np.float64]
    command_delay_nominal_steps: NDArray[np.float64]
    sensor_delay_nominal_steps: NDArray[np.float64]
    lag_s: NDArray[np.float64]
    lag_nominal_s: NDArray[np.float64]
    speed_ratio: NDArray[np.float64]
    noise_std_N: NDArray[np.float64]
    noise_nominal_N: NDArray[np.float64]
    amplitude_m: NDArray[np.float64]
    frequency_Hz: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    start_height_m: NDArray[np.float64]
    max_speed_m_s: NDArray[np.float64]
    tare_offset_N: NDArray[np.float64]
    period_s: float = 0.01

    @property
    def n(self) -> int:
        return int(self.reference_N.shape[0])

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        """Every per-world array by name (float64)."""
        return {f.name: np.asarray(getattr(self, f.name), dtype=float) for f in fields(self) if f.name != "period_s"}

    @classmethod
    def concatenate(cls, parts: list[Worlds]) -> Worlds:
        if len({p.period_s for p in parts}) != 1:
            raise InputError("worlds of different periods cannot share a batch")
        arrs = {k: np.concatenate([p.arrays()[k] for p in parts]) for k in parts[0].arrays()}
        return cls(**arrs, period_s=parts[0].period_s)

    def elastic_force_N(self, depth_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """The elastic law f_e(x) [N] of every world at depths ``depth_m`` (n,) (NumPy)."""
        x = np.maximum(np.asarray(depth_m, dtype=float), 0.0)
        fe_exp = self.a_N * np.exp(np.minimum(-self.b_per_m * x, 700.0)) + self.c_N
        fe_pow = self.power_force_N * (x / self.power_depth_m) ** self.power_exponent
        return np.maximum(np.where(self.law > 0.5, fe_pow, fe_exp), 0.0)

    def depth_at_force_m(self, force_N: NDArray[np.float64]) -> NDArray[np.float64]:
        """The depth [m] at which the elastic law gives ``force_N`` (n,)."""
        f = np.asarray(force_N, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            x_exp = np.log((f - self.c_N) / self.a_N) / -self.b_per_m
            x_pow = self.power_depth_m * (f / self.power_force_N) ** (1.0 / self.power_exponent)
        return np.where(self.law > 0.5, x_pow, x_exp)

    def travel_time_s(self, f_min_N: float = 0.5) -> NDArray[np.float64]:
        """t_lb [s]: full-speed travel from contact (f_min) to the settling band on the elastic law."""
        band = np.maximum(BAND_REL * self.reference_N, BAND_ABS_N)
        x0 = self.depth_at_force_m(np.full(self.n, f_min_N))
        x1 = self.depth_at_force_m(self.reference_N - band)
        return np.maximum(x1 - x0, 0.0) / self.max_speed_m_s + 1e-9


def _loguniform(rng: np.random.Generator, lo: float, hi: float, n: int) -> NDArray[np.float64]:
    return np.exp(rng.uniform(math.log(lo), math.log(hi), n))


def sample_worlds(ranges: WorldRanges, n: int, rng: np.random.Generator) -> Worlds:
    """Draw ``n`` training worlds from ``ranges`` (deterministic for a given generator state)."""
    u = rng.uniform
    ref = u(*ranges.reference_N, n)
    law = (u(0.0, 1.0, n) >= ranges.exponential_share).astype(float)
    # Exponential law: rate and amplitude, redrawn until 20 N lies in the depth range.
    b = -_loguniform(rng, *ranges.exp_rate_per_m, n)
    a = _loguniform(rng, *ranges.exp_amplitude_N, n)
    dlo, dhi = ranges.depth_at_20N_m
    for _ in range(100):
        d20 = np.log((20.0 + a) / a) / -b
        bad = (d20 < dlo) | (d20 > dhi)
        if not bad.any():
            break
        k = int(bad.sum())
        b[bad] = -_loguniform(rng, *ranges.exp_rate_per_m, k)
        a[bad] = _loguniform(rng, *ranges.exp_amplitude_N, k)
    c = -a
    p_depth = u(dlo, dhi, n)
    p_exp = u(*ranges.power_exponent, n)
    # Relaxation: one or two Prony terms sharing the total relaxing fraction.
    total = u(*ranges.relaxation_total, n)
    split = np.where(u(0.0, 1.0, n) < 0.5, 1.0, u(0.2, 0.8, n))
    g = np.stack([total * split, total * (1.0 - split)], axis=1)
    tau = np.stack([_loguniform(rng, *ranges.relaxation_tau_s, n), _loguniform(rng, *ranges.relaxation_tau_s, n)],
                   axis=1)
    dl, dh = ranges.delay_steps
    nc = rng.integers(dl, dh + 1, n).astype(float)
    ns = rng.integers(dl, dh + 1, n).astype(float)

    def nominal(true: NDArray[np.float64]) -> NDArray[np.float64]:
        off = (u(0.0, 1.0, n) < ranges.nominal_delay_error_share) * rng.choice([-1.0, 1.0], n)
        return np.clip(true + off, 0.0, float(MAX_DELAY_STEPS - 1))

    lag = _loguniform(rng, *ranges.lag_s, n)
    lag_nom = lag * np.where(u(0.0, 1.0, n) < 0.5, 1.0, u(*ranges.nominal_lag_ratio, n))
    ratio = np.where(u(0.0, 1.0, n) < ranges.unit_speed_ratio_share, 1.0, u(*ranges.speed_ratio, n))
    noise = u(*ranges.noise_std_N, n)
    breathing = u(0.0, 1.0, n) < ranges.breathing_share
    amp = np.where(breathing, u(*ranges.breathing_amplitude_m, n), u(0.0, 3e-4, n))
    freq = u(*ranges.breathing_frequency_Hz, n)
    return Worlds(
        reference_N=ref, law=law, a_N=a, b_per_m=b, c_N=c,
        power_force_N=np.full(n, 20.0), power_depth_m=p_depth, power_exponent=p_exp,
        prony_g=g, prony_tau_s=tau,
        command_delay_steps=nc, sensor_delay_steps=ns,
        command_delay_nominal_steps=nominal(nc), sensor_delay_nominal_steps=nominal(ns),
        lag_s=lag, lag_nominal_s=lag_nom, speed_ratio=ratio,
        noise_std_N=noise, noise_nominal_N=noise * u(0.8, 1.25, n),
        amplitude_m=amp, frequency_Hz=freq, phase_rad=u(0.0, 2.0 * math.pi, n),
        # Just above the surface at its highest: the approach takes at most a few tenths of a second.
        start_height_m=amp + u(3e-4, 1.2e-3, n),
        max_speed_m_s=u(*ranges.max_speed_m_s, n),
        tare_offset_N=rng.normal(0.0, 1.0, n) * noise / math.sqrt(50.0),
        period_s=ranges.period_s,
    )


def world_from_zone(zone: ZoneConfig, robot: RobotConfig, sensor: SensorConfig, reference_N: float, *,
                    nominal_robot: RobotConfig | None = None, nominal_sensor: SensorConfig | None = None,
                    phase_rad: float = 0.0, tare_offset_N: float = 0.0) -> Worlds:
    """One world (n = 1) of a scenario's zone: what the simulator of ``zone`` on ``robot`` does.

    ``nominal_robot``/``nominal_sensor`` are what the controller is told (default: the true
    ones; the controller is never told ``velocity_gain``, the world's speed ratio).
    ``phase_rad`` and ``tare_offset_N`` are the simulator's per-seed draws.
    """
    if len(zone.relaxation) > N_PRONY:
        raise InputError(f"zone {zone.name!r} has {len(zone.relaxation)} Prony terms; the model holds {N_PRONY}")
    for name, v in (("command_delay_steps", robot.command_delay_steps), ("delay_steps", sensor.delay_steps)):
        if v >= MAX_DELAY_STEPS:
            raise InputError(f"{name} = {v}: the model holds delays up to {MAX_DELAY_STEPS - 1} periods")
    nr, ns = nominal_robot or robot, nominal_sensor or sensor
    g = np.zeros((1, N_PRONY))
    tau = np.ones((1, N_PRONY))
    for i, t in enumerate(zone.relaxation):
        g[0, i], tau[0, i] = t.g, t.tau_s
    fm = zone.force_model
    one = lambda v: np.array([float(v)])  # noqa: E731
    return Worlds(
        reference_N=one(reference_N), law=one(0.0), a_N=one(fm.a), b_per_m=one(fm.b), c_N=one(fm.c),
        power_force_N=one(20.0), power_depth_m=one(0.01), power_exponent=one(2.0),
        prony_g=g, prony_tau_s=tau,
        command_delay_steps=one(robot.command_delay_steps), sensor_delay_steps=one(sensor.delay_steps),
        command_delay_nominal_steps=one(nr.command_delay_steps), sensor_delay_nominal_steps=one(ns.delay_steps),
        lag_s=one(robot.tracking_time_constant_s), lag_nominal_s=one(nr.tracking_time_constant_s),
        speed_ratio=one(getattr(robot, "velocity_gain", 1.0)),
        noise_std_N=one(sensor.noise_std_N), noise_nominal_N=one(ns.noise_std_N),
        amplitude_m=one(zone.surface_motion.amplitude_m), frequency_Hz=one(zone.surface_motion.frequency_Hz),
        phase_rad=one(phase_rad), start_height_m=one(robot.start_height_m), max_speed_m_s=one(robot.max_speed_m_s),
        tare_offset_N=one(tare_offset_N), period_s=robot.period_s,
    )


# ------------------------------------------------------------------------------------------
# The model
# ------------------------------------------------------------------------------------------


@dataclass
class Rollout:
    """Traces of a batched rollout, each (n, steps): one row per world, one column per period.

    ``time_s`` (steps,) is the time of each reading; ``true_force_N`` the contact force at it
    (what the metrics use), ``force_N`` the reading, ``gain`` the loop gain the policy asked
    for, ``kp`` the Kp the PI would use (the controller's log has NaN outside REGULATE),
    ``bound`` whether the safety bound set it in REGULATE, ``regulate`` whether the controller
    was in REGULATE, ``velocity_m_s`` the command.
    """

    time_s: NDArray[np.float64]
    true_force_N: NDArray[np.float64]
    force_N: NDArray[np.float64]
    gain: NDArray[np.float64]
    kp: NDArray[np.float64]
    bound: NDArray[np.bool_]
    regulate: NDArray[np.bool_]
    velocity_m_s: NDArray[np.float64]
    stiffness_N_m: NDArray[np.float64]
    predicted_force_N: NDArray[np.float64]


def _onehot(n: NDArray[np.float64]) -> NDArray[np.float32]:
    return (np.arange(MAX_DELAY_STEPS)[None, :] == np.asarray(n)[:, None]).astype(np.float32)


def _world_inputs(worlds: Worlds, consts: ControllerConstants, dtype: Any = np.float32) -> dict[str, NDArray[Any]]:
    """Per-world constants of the scan (float32 unless told), derived once in NumPy."""
    T, h = worlds.period_s, worlds.period_s / _SUBSTEPS
    w = worlds.arrays()
    g = w["prony_g"]
    tau = np.maximum(w["prony_tau_s"], 1e-6)
    alpha = np.exp(-h / tau)
    lag = w["lag_s"]
    lag_nom = w["lag_nominal_s"]
    td = np.array([estimate_loop_latency_s(T, int(a), int(b), float(c)) for a, b, c in zip(
        w["command_delay_nominal_steps"], w["sensor_delay_nominal_steps"], lag_nom, strict=True)])
    band = np.maximum(BAND_REL * w["reference_N"], BAND_ABS_N)
    out = {
        "r": w["reference_N"], "band": band, "law": w["law"], "a": w["a_N"], "b": w["b_per_m"], "c": w["c_N"],
        "pk": w["power_force_N"], "pd": w["power_depth_m"], "pn": w["power_exponent"],
        "g": g, "alpha": alpha, "beta": tau * (1.0 - alpha) / h, "g_inf": 1.0 - g.sum(axis=1),
        "keep": 1.0 - np.where(lag > 0, np.exp(-h / np.maximum(lag, 1e-9)), 0.0),
        "keep_nom": 1.0 - np.where(lag_nom > 0, np.exp(-T / np.maximum(lag_nom, 1e-9)), 0.0),
        "oh_nc": _onehot(w["command_delay_steps"]), "oh_ns": _onehot(w["sensor_delay_steps"]),
        "oh_nc_nom": _onehot(w["command_delay_nominal_steps"]), "oh_ns_nom": _onehot(w["sensor_delay_nominal_steps"]),
        "ratio": w["speed_ratio"], "sigma": w["noise_std_N"], "sigma_nom": w["noise_nominal_N"],
        "amp": w["amplitude_m"], "omega": 2.0 * math.pi * w["frequency_Hz"], "phase": w["phase_rad"],
        "h0": w["start_height_m"], "vmax": w["max_speed_m_s"], "tare": w["tare_offset_N"],
        "td": td, "ti": consts.integral_time_per_latency * td,
        "v_app": np.minimum(consts.approach_speed_m_s, w["max_speed_m_s"]),
    }
    return {k: np.asarray(v, dtype=dtype) for k, v in out.items()}


def mlp_gain(params: Any, features: Any, g_max: float) -> Any:
    """The network in JAX: tanh hidden layers, ``g = g_max·sigmoid(z)``; features (..., 9) → g (...)."""
    import jax
    import jax.numpy as jnp

    h = features
    for w, b in params[:-1]:
        h = jnp.tanh(h @ w + b)
    w, b = params[-1]
    return g_max * jax.nn.sigmoid((h @ w + b)[..., 0])


def jax_features(r: Any, f: Any, f_pred: Any, s: Any, s_up: Any, v: Any, T: float, td: Any, vmax: Any,
                 sigma: Any, pending: Any) -> Any:
    """:func:`adaptforce.adaptation.learned_gain.learned_features` in JAX (stacked on the last axis)."""
    import jax.numpy as jnp

    inv_b = 1.0 / jnp.maximum(BAND_REL * r, BAND_ABS_N)
    sT = s * T * inv_b
    ds = s_up - s
    return jnp.stack([
        jnp.arcsinh((r - f_pred) * inv_b), jnp.arcsinh((r - f) * inv_b), jnp.arcsinh(sT * v),
        jnp.log(sT * vmax), ds / s, sigma * inv_b, jnp.log(td / T) + 0.0 * r,
        (f_pred - f) / (jnp.maximum(f, 0.0) + 1.0), jnp.arcsinh(ds * pending * inv_b),
    ], axis=-1)


GainFn = Callable[[Any, Any], Any]
"""``gain_fn(params, features (n, 9)) -> g (n,)``: the policy inside the rollout."""


def _periods_until(k0: int, period_s: float, duration_s: float) -> int:
    """Periods d until (k0 + d)·T − k0·T ≥ duration in float64, as the mode machine's clock sees it."""
    d = 1
    while (k0 + d) * period_s - k0 * period_s < duration_s:
        d += 1
    return d


def _shift(buf: Any, new: Any) -> Any:
    """Push ``new`` (n,) into a delay line (n, L): column j holds the value of j periods ago."""
    import jax.numpy as jnp

    return jnp.concatenate([new[:, None], buf[:, :-1]], axis=1)


def _scan_rollout(gain_fn: GainFn, params: Any, inp: dict[str, Any], noise: Any, consts: ControllerConstants,
                  T: float) -> Any:
    """The batched closed loop (traced by JAX). Returns the per-period traces, each (steps, n)."""
    import jax
    import jax.numpy as jnp

    n = inp["r"].shape[0]
    h = T / _SUBSTEPS
    fdt = inp["r"].dtype  # float32 for training; float64 for a validation run (see rollout)
    zeros = jnp.zeros(n, dtype=fdt)
    c = consts
    f0 = c.detector_offset_N
    prior_scale = 1.0 + f0  # the detector's prior holds at 1 N
    beta0 = min(max(c.initial_stiffness_N_m, c.stiffness_min_N_m), c.stiffness_max_N_m) / prior_scale
    info_floor = c.detector_prior_weight_m2 * prior_scale * prior_scale
    sel = lambda buf, oh: jnp.sum(buf * oh, axis=1)  # noqa: E731
    steps = noise.shape[0]
    # Lost contact: the mode machine compares float times, k·T − k₀·T ≥ contact_lost_s, which
    # takes 5 or 6 periods at 100 Hz depending on k₀: the same table keeps the model exact.
    need = jnp.asarray(np.array([_periods_until(k0, T, c.contact_lost_s) for k0 in range(steps + 1)],
                                dtype=np.int32))
    r, band_i, ti = inp["r"], c.integral_band_N, inp["ti"]
    vmax, ilim = inp["vmax"], c.integral_limit_m_s

    def clamp_s(s: Any) -> Any:
        return jnp.clip(s, c.stiffness_min_N_m, c.stiffness_max_N_m)

    def elastic(x: Any) -> Any:
        xp = jnp.maximum(x, 1e-12)
        fe_exp = inp["a"] * jnp.exp(jnp.minimum(-inp["b"] * xp, _EXP_CLIP)) + inp["c"]
        fe_pow = inp["pk"] * jnp.power(xp / inp["pd"], inp["pn"])
        fe = jnp.where(inp["law"] > 0.5, fe_pow, fe_exp)
        return jnp.where((x > 0.0) & (fe > 0.0), fe, 0.0)

    state0 = {
        "k": jnp.zeros((), dtype=jnp.int32),
        "p": zeros, "p_cmd": zeros, "cmd": jnp.zeros((n, MAX_DELAY_STEPS)), "fe": zeros,
        "y": jnp.zeros((n, N_PRONY)), "F": jnp.zeros((n, MAX_DELAY_STEPS)),
        "mode": zeros, "since": jnp.full(n, -1, dtype=jnp.int32),
        # Controller: the detector's position line and its recursion, the PI, the arm model.
        "pos": jnp.zeros((n, MAX_DELAY_STEPS)), "pos_n": zeros,
        "beta": zeros + beta0, "info": zeros + info_floor, "res": 2.0 * inp["sigma_nom"] ** 2,
        "ax": zeros, "af": zeros, "aok": zeros, "integral": zeros, "v_last": zeros,
        "q_cmd": zeros, "q_hist": jnp.zeros((n, MAX_DELAY_STEPS)), "q": zeros,
    }

    def step(st: dict[str, Any], z: Any) -> tuple[dict[str, Any], tuple[Any, ...]]:
        k = st["k"]
        t = k.astype(fdt) * T
        # -- the reading -------------------------------------------------------------------
        x_meas = st["p"]
        f_true = st["F"][:, 0]
        f = sel(st["F"], inp["oh_ns"]) - inp["tare"] + inp["sigma"] * z
        # -- the mode machine: contact, lost contact (PID reset on every transition) --------
        approach = st["mode"] < 0.5
        low = ~approach & (f < c.contact_lost_N)
        since = st["since"]
        to_reg = approach & (f >= c.f_min_N)
        to_app = low & (since >= 0) & (k - since >= need[jnp.maximum(since, 0)])
        since = jnp.where(low & ~to_app, jnp.where(since >= 0, since, k), -1)
        regulate = (approach & to_reg) | (~approach & ~to_app)
        integral = jnp.where(to_reg | to_app, 0.0, st["integral"])
        # -- the exponential stiffness detector (ExponentialStiffness.update) ---------------
        pos = _shift(st["pos"], x_meas)
        pos_n = st["pos_n"] + 1.0
        x_al = sel(pos, inp["oh_ns_nom"])
        aligned = pos_n > jnp.sum(inp["oh_ns_nom"] * jnp.arange(MAX_DELAY_STEPS), axis=1)
        learn = aligned & (f >= c.detector_min_force_N)
        use = learn & (st["aok"] > 0.5)
        dx = jnp.where(use, x_al - st["ax"], 0.0)
        df = f - st["af"]
        fm = 0.5 * (f + st["af"])
        phi = (jnp.maximum(fm, 0.0) + f0) * dx
        err = df - st["beta"] * phi
        res = jnp.where(use, st["res"] + 0.05 * (err * err - st["res"]), st["res"])
        info_new = jnp.maximum(st["info"] * jnp.exp(-jnp.abs(dx) / c.detector_memory_m), info_floor) + phi * phi
        info = jnp.where(use, info_new, st["info"])
        scale = jnp.maximum(f, 0.0) + f0
        beta_new = jnp.clip(st["beta"] + phi * err / info, c.stiffness_min_N_m / scale, c.stiffness_max_N_m / scale)
        beta = jnp.where(use, beta_new, st["beta"])
        ax = jnp.where(learn, x_al, st["ax"])
        af = jnp.where(learn, f, st["af"])
        aok = learn.astype(fdt)
        s_hat = clamp_s(beta * scale)
        s_up = clamp_s((beta + c.stiffness_confidence * jnp.sqrt(jnp.maximum(res / info, 1e-20))) * scale)
        # -- the prediction: motion since the reading + own commands still in flight --------
        pending = (x_meas - x_al) + (st["q_cmd"] - st["q"])
        # control.prediction.predicted_force_N: the detector's law s = β·(f + f₀) integrated over it.
        a_p = jnp.maximum(f, 0.0) + f0
        f_pred = f + a_p * (jnp.exp(jnp.minimum(s_hat * pending / a_p, 5.0)) - 1.0)
        # -- the gain: policy, safety bound ---------------------------------------------------
        feats = jax_features(r, f, f_pred, s_hat, s_up, st["v_last"], T, inp["td"], vmax, inp["sigma_nom"], pending)
        g = gain_fn(params, feats)
        kp_pol = g / (s_hat * T)
        kp_max = c.prediction_gain_limit / (s_up * T)
        bound = kp_pol > kp_max
        kp = jnp.minimum(kp_pol, kp_max)
        # -- the PI: P on the predicted error, banded integral on the measured one -----------
        e_p = r - f_pred
        e = r - f
        ki = kp / ti
        in_band = (e >= -band_i) & (e <= band_i)
        trial = integral + e * T
        i_try = ki * trial
        i_trial = jnp.clip(i_try, -ilim, ilim)
        trial = jnp.where(i_try > ilim, ilim / ki, jnp.where(i_try < -ilim, -ilim / ki, trial))
        u_try = kp * e_p + i_trial
        sat = ((u_try > vmax) & (e > 0.0)) | ((u_try < -vmax) & (e < 0.0))
        integral = jnp.where(in_band & ~sat, trial, integral)
        i_term = jnp.clip(ki * integral, -ilim, ilim)
        v_reg = jnp.clip(kp * e_p + i_term, -vmax, vmax)
        v = jnp.where(regulate, v_reg, inp["v_app"])
        integral = jnp.where(regulate, integral, 0.0)
        # -- the controller's arm model (nominal delay and lag) -------------------------------
        q_cmd = st["q_cmd"] + v * T
        q_hist = _shift(st["q_hist"], q_cmd)
        q = st["q"] + (sel(q_hist, inp["oh_nc_nom"]) - st["q"]) * inp["keep_nom"]
        # -- the world: one period of the arm and the tissue ---------------------------------
        # A mis-scaled interface scales the travel (SimulatedArm's velocity_gain), within the
        # speed limit; the actual motion is limited again per substep.
        v_w = jnp.clip(v * inp["ratio"], -vmax, vmax)
        p_cmd = st["p_cmd"] + v_w * T
        cmd = _shift(st["cmd"], p_cmd)
        target = sel(cmd, inp["oh_nc"])
        p, fe_prev, y = st["p"], st["fe"], st["y"]
        F = fe_prev
        max_step = vmax * h
        for j in range(1, _SUBSTEPS + 1):
            p = p + jnp.clip((target - p) * inp["keep"], -max_step, max_step)
            surf = inp["h0"] + inp["amp"] * jnp.sin(inp["omega"] * (t + j * h) + inp["phase"])
            fe = elastic(p - surf)
            y = inp["alpha"] * y + inp["beta"] * (fe - fe_prev)[:, None]
            F = inp["g_inf"] * fe + jnp.sum(inp["g"] * y, axis=1)
            F = jnp.where(F > 0.0, F, 0.0)
            fe_prev = fe
        new = {
            "k": k + 1, "p": p, "p_cmd": p_cmd, "cmd": cmd, "fe": fe_prev, "y": y, "F": _shift(st["F"], F),
            "mode": regulate.astype(fdt), "since": since,
            "pos": pos, "pos_n": pos_n, "beta": beta, "info": info, "res": res, "ax": ax, "af": af, "aok": aok,
            "integral": integral, "v_last": v, "q_cmd": q_cmd, "q_hist": q_hist, "q": q,
        }
        return new, (f_true, f, g, kp, bound, regulate, v, s_hat, f_pred)

    _, traces = jax.lax.scan(step, state0, noise)
    return traces


def rollout(gain_fn: GainFn, params: Any, worlds: Worlds, noise_z: NDArray[np.float64], *,
            consts: ControllerConstants | None = None, float64: bool = False) -> Rollout:
    """Run the batched closed loop once (jitted per shape) and return its traces (NumPy).

    Parameters
    ----------
    gain_fn, params
        The policy: ``gain_fn(params, features) -> g`` (:func:`mlp_gain` on a network, or a
        constant for an analytic rule).
    worlds : Worlds
    noise_z : array (n, steps)
        Standard normal draws of the sensor noise, one per world and period (scaled by each
        world's σ); the number of columns sets the length of the run.
    consts : ControllerConstants
        The controller being modelled (default: the improved controller's defaults).
    float64 : bool
        Run in double precision (inside ``jax.enable_x64``), as the simulator does: for
        validation. Training runs in float32, which is 2-3× faster; ``params`` must then be
        float64 arrays too (:func:`policy_params` with ``float64=True``).
    """
    import jax
    import jax.numpy as jnp

    consts = consts or ControllerConstants()
    dtype = np.float64 if float64 else np.float32
    with jax.enable_x64(float64):
        inp = {k: jnp.asarray(v) for k, v in _world_inputs(worlds, consts, dtype).items()}
        z = jnp.asarray(np.asarray(noise_z, dtype=dtype).T)
        fn = jax.jit(lambda p, i, zz: _scan_rollout(gain_fn, p, i, zz, consts, worlds.period_s))
        out = [np.asarray(a).T for a in fn(params, inp, z)]
    steps = z.shape[0]
    return Rollout(time_s=np.arange(steps) * worlds.period_s, true_force_N=out[0].astype(float),
                   force_N=out[1].astype(float), gain=out[2].astype(float), kp=out[3].astype(float),
                   bound=out[4].astype(bool) & out[5].astype(bool), regulate=out[5].astype(bool),
                   velocity_m_s=out[6].astype(float),
                   stiffness_N_m=out[7].astype(float), predicted_force_N=out[8].astype(float))


def constant_gain(g: float) -> GainFn:
    """A policy that asks for the same loop gain everywhere (the Smith rule's κ, or an ablation)."""
    import jax.numpy as jnp

    return lambda params, feats: jnp.full(feats.shape[:-1], g, dtype=feats.dtype)


# ------------------------------------------------------------------------------------------
# Metrics and cost
# ------------------------------------------------------------------------------------------


@dataclass
class PressMetrics:
    """Per-world metrics of a rollout, as :mod:`adaptforce.evaluation.metrics` defines them (n,)."""

    settle_s: NDArray[np.float64]  # NaN when not settled
    travel_time_s: NDArray[np.float64]  # t_lb
    overshoot_N: NDArray[np.float64]
    steady_rms_N: NDArray[np.float64]
    bound_share: NDArray[np.float64]  # share of REGULATE periods the safety bound set Kp

    @property
    def settle_ratio(self) -> NDArray[np.float64]:
        """settle / t_lb (inf when not settled)."""
        return np.where(np.isfinite(self.settle_s), self.settle_s / self.travel_time_s, np.inf)

    def summary(self) -> dict[str, float]:
        """Median and worst of each metric over the worlds."""
        ratio = self.settle_ratio
        return {"median_settle_ratio": float(np.median(ratio)), "p90_settle_ratio": float(np.quantile(ratio, 0.9)),
                "worst_settle_ratio": float(np.max(ratio)), "worst_overshoot_N": float(np.max(self.overshoot_N)),
                "p90_overshoot_N": float(np.quantile(self.overshoot_N, 0.9)),
                "median_steady_rms_N": float(np.median(self.steady_rms_N)),
                "worst_steady_rms_N": float(np.max(self.steady_rms_N)),
                "bound_share": float(np.mean(self.bound_share)), "unsettled": int(np.sum(~np.isfinite(self.settle_s)))}


def press_metrics(ro: Rollout, worlds: Worlds, f_min_N: float = 0.5) -> PressMetrics:
    """Settling time, overshoot and steady-state RMS of each world on the true force (NumPy).

    The definitions of :func:`adaptforce.evaluation.metrics.compute_metrics`: settled when the
    last sample is in the band, the settling time is that of the first sample of the final
    in-band stretch after contact.
    """
    f, t = ro.true_force_N, ro.time_s
    r = worlds.reference_N[:, None]
    band = np.maximum(BAND_REL * r, BAND_ABS_N)
    _n, steps = f.shape
    contact = f >= f_min_N
    has = contact.any(axis=1)
    ci = np.where(has, contact.argmax(axis=1), steps - 1)
    out = np.abs(f - r) > band
    last_out = np.where(out.any(axis=1), steps - 1 - out[:, ::-1].argmax(axis=1), -1)
    si = np.maximum(last_out + 1, ci)
    # Settled: the final in-band stretch dwells SETTLE_DWELL_S up to the end (metrics.compute_metrics).
    T = worlds.period_s
    settled = has & ~out[:, -1] & ((steps - 1 - si) * T >= SETTLE_DWELL_S - 0.5 * T)
    settle = np.where(settled, t[np.minimum(si, steps - 1)] - t[ci], np.nan)
    after = np.arange(steps)[None, :] >= ci[:, None]
    overshoot = np.where(has, np.maximum(np.max(np.where(after, f, -np.inf), axis=1) - r[:, 0], 0.0), 0.0)
    window = t > t[-1] - 1.0
    rms = np.sqrt(np.mean((f[:, window] - r) ** 2, axis=1))
    reg = ro.regulate.sum(axis=1)
    share = np.where(reg > 0, (ro.bound & ro.regulate).sum(axis=1) / np.maximum(reg, 1), 0.0)
    return PressMetrics(settle, worlds.travel_time_s(f_min_N), overshoot, rms, share)


@dataclass(frozen=True)
class CostWeights:
    """Weights of a press's cost (:func:`press_costs`); every term is dimensionless."""

    settle: float = 1.0  # settle / t_lb − 1: the excess over the physical limit (unsettled: time in contact / t_lb + 2)
    itae: float = 0.05  # Σ τ·|e|/band·T/t_lb after 0.7 travel times
    overshoot: float = 6.0  # (clip(overshoot − 0.3 N, 0, 2 N) / 0.5 N)²
    overshoot_hard: float = 10.0  # clip(overshoot − 1 N, 0, 5 N) / 1 N: the goal's limit
    steady: float = 2.0  # (min(steady-state RMS, 1.5 N) / 0.3 N)²
    bound: float = 4.0  # relu(share of periods the safety bound sets Kp − 0.1)
    settle_cap: float = 40.0  # a ratio beyond this counts as this (impossible worlds do not dominate)
    # A candidate's loss compares each press with the constant loop gain ``reference_gain`` on the
    # same world and noise: the mean of log((cost + floor)/(reference cost + floor)) over the presses, plus
    # ``worst_weight`` × the mean of its worst ``worst_share``. Worlds differ in difficulty by
    # orders of magnitude; the ratio makes each count by how much better (or worse) it went.
    reference_gain: float = 0.6
    floor: float = 0.25
    worst_share: float = 0.25
    worst_weight: float = 0.5


def press_costs(f_true: Any, bound: Any, regulate: Any, r: Any, t_lb: Any, weights: CostWeights, T: float,
                f_min_N: float) -> tuple[Any, ...]:
    """The cost of each press (JAX) from traces (steps, n): the goals' metrics, combined.

    Returns ``(cost, settle_ratio, overshoot_N, steady_rms_N, bound_share)``, each (n,). The
    metrics follow :func:`press_metrics`; an unsettled press has the ratio of its time in
    contact plus 2.
    """
    import jax.numpy as jnp

    steps = f_true.shape[0]
    band = jnp.maximum(BAND_REL * r, BAND_ABS_N)
    e = f_true - r
    k = jnp.arange(steps)[:, None]
    contact = f_true >= f_min_N
    has = contact.any(axis=0)
    ci = jnp.where(has, jnp.argmax(contact, axis=0), steps - 1)
    out = jnp.abs(e) > band
    last_out = jnp.max(jnp.where(out, k, -1), axis=0)
    si = jnp.maximum(last_out + 1, ci)
    settled = has & ~out[-1] & ((steps - 1 - si) * T >= SETTLE_DWELL_S - 0.5 * T)
    ratio_settled = (si - ci) * T / t_lb
    ratio = jnp.where(settled, ratio_settled, (steps - ci) * T / t_lb + 2.0)
    after = k >= ci[None, :]
    overshoot = jnp.where(has, jnp.maximum(jnp.max(jnp.where(after, e, -1e3), axis=0), 0.0), 0.0)
    last = round(1.0 / T)
    rms = jnp.sqrt(jnp.mean(e[-last:] ** 2, axis=0))
    tau = jnp.maximum((k - ci[None, :]) * T, 0.0) / t_lb
    itae = jnp.sum(jnp.where(after & (tau > 0.7), tau * jnp.abs(e) / band, 0.0), axis=0) * T / t_lb
    reg = regulate.astype(jnp.float32)
    share = jnp.sum(bound.astype(jnp.float32) * reg, axis=0) / jnp.maximum(jnp.sum(reg, axis=0), 1.0)
    w = weights
    # Every term is bounded: a world no controller can handle (2 mm of breathing on bone) must
    # not decide the ranking by the chaos of its failure.
    cost = (w.settle * (jnp.minimum(ratio, w.settle_cap) - 1.0) + w.itae * jnp.minimum(itae, w.settle_cap)
            + w.overshoot * (jnp.clip(overshoot - 0.3, 0.0, 2.0) / 0.5) ** 2
            + w.overshoot_hard * jnp.clip(overshoot - 1.0, 0.0, 5.0)
            + w.steady * (jnp.minimum(rms, 1.5) / 0.3) ** 2 + w.bound * jnp.maximum(share - 0.1, 0.0))
    return cost, ratio, overshoot, rms, share


def aggregate_cost(costs: NDArray[np.float64], reference: NDArray[np.float64], weights: CostWeights) -> NDArray[
        np.float64]:
    """A candidate's loss from its presses' costs (..., n) and the reference rule's on the same presses (n,).

    mean(x) + worst_weight · mean(worst share of x), x = log((cost + floor)/(reference + floor)): 0 for
    the reference rule itself, negative where a candidate does better.
    """
    fl = weights.floor
    x = np.sort(np.log((np.asarray(costs, dtype=float) + fl) / (np.asarray(reference, dtype=float) + fl)),
                axis=-1)
    n_worst = max(1, round(weights.worst_share * x.shape[-1]))
    return x.mean(axis=-1) + weights.worst_weight * x[..., -n_worst:].mean(axis=-1)


# ------------------------------------------------------------------------------------------
# Training: evolution strategies on the batched closed loop
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClosedLoopConfig:
    """How :func:`train_closed_loop` trains (defaults: about 15 s on two cores).

    Evolution strategies (antithetic, rank-shaped, Adam): each update draws ``worlds`` fresh
    worlds and noise, runs the closed loop for ``2·pairs`` perturbed networks and the reference
    rule (:attr:`CostWeights.reference_gain`) on all of them (the same worlds and noise for all:
    common random numbers), and steps along the rank-weighted perturbations. Backpropagation
    through time was measured and not chosen: compiling the gradient of the 250-period scan
    took 16-25 s and an update 0.1-0.65 s on two cores, against 2-5 s and ~0.1 s for the
    forward-only population; and the settling time, the goal, has no useful gradient.

    Attributes
    ----------
    hidden : tuple of int
        Hidden layer widths (tanh).
    g_max, g_init : float
        Largest loop gain the network can ask for (its sigmoid's scale); the gain it starts at.
    iterations : int
        ES updates.
    pairs : int
        Antithetic pairs of perturbations per update.
    worlds : int
        Worlds (presses) per update, shared by the whole population.
    sigma : float
        Standard deviation of the parameter perturbations.
    learning_rate : float
        Adam's step size on the ES gradient.
    final_fraction : float
        Both decay geometrically to this fraction of their start by the last update (a finer
        search once the coarse one has found the basin).
    duration_s : float
        Simulated time per press, from just above the surface [s].
    eval_worlds : int
        Held-out worlds for the evaluation after training (0: none); a divisor of :attr:`rows`
        reuses the compiled model.
    seed : int
        Seeds initialisation, perturbations, worlds and noise.
    ranges : WorldRanges
        The training distribution.
    cost : CostWeights
    """

    hidden: tuple[int, ...] = (8,)
    g_max: float = 1.2
    g_init: float = 0.6
    iterations: int = 80
    pairs: int = 12
    worlds: int = 48
    sigma: float = 0.1
    learning_rate: float = 0.05
    final_fraction: float = 0.3
    duration_s: float = 2.5
    eval_worlds: int = 150
    seed: int = 0
    ranges: WorldRanges = field(default_factory=WorldRanges)
    cost: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        if not self.hidden or any(n < 1 for n in self.hidden):
            raise InputError(f"hidden must be positive widths, got {self.hidden}")
        if not 0.0 < self.g_init < self.g_max <= 2.0:
            raise InputError(f"need 0 < g_init < g_max <= 2, got g_init {self.g_init}, g_max {self.g_max}")
        if self.iterations < 0 or self.pairs < 1 or self.worlds < 1 or self.eval_worlds < 0:
            raise InputError("iterations >= 0, pairs >= 1, worlds >= 1 and eval_worlds >= 0 are required")
        if not (self.sigma > 0.0 and self.learning_rate > 0.0 and 0.0 < self.final_fraction <= 1.0):
            raise InputError("sigma and learning_rate must be > 0, final_fraction in (0, 1]")
        if not self.duration_s > 1.0:
            raise InputError(f"duration_s must be > 1 s (the steady state is the last second), got {self.duration_s}")

    @classmethod
    def quick(cls, **overrides: Any) -> ClosedLoopConfig:
        """A few seconds' training for tests and CI (not a controller to use)."""
        base = {"iterations": 6, "pairs": 4, "worlds": 12, "duration_s": 1.5, "eval_worlds": 36}
        return cls(**{**base, **overrides})

    @property
    def rows(self) -> int:
        """Simulated presses per update: (2·pairs + 1)·worlds (the population and the reference rule)."""
        return (2 * self.pairs + 1) * self.worlds


def mlp_gain_rows(params: Any, features: Any, g_max: float) -> Any:
    """:func:`mlp_gain` with one network per row: weights (n, n_in, n_out), biases (n, n_out)."""
    import jax
    import jax.numpy as jnp

    h = features
    for w, b in params[:-1]:
        h = jnp.tanh(jnp.einsum("ni,nio->no", h, w) + b)
    w, b = params[-1]
    return g_max * jax.nn.sigmoid(jnp.einsum("ni,nio->no", h, w)[:, 0] + b[:, 0])


class _Layout:
    """Flattening of the network's parameters into one vector (the ES search space)."""

    def __init__(self, sizes: tuple[int, ...]) -> None:
        self.shapes = [((sizes[i], sizes[i + 1]), (sizes[i + 1],)) for i in range(len(sizes) - 1)]
        self.size = sum(a * b + b for (a, b), _ in self.shapes)

    def unflatten(self, theta: NDArray[np.float64]) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        out, i = [], 0
        for (a, b), _ in self.shapes:
            w = theta[i:i + a * b].reshape(a, b)
            i += a * b
            out.append((w, theta[i:i + b]))
            i += b
        return out

    def unflatten_rows(self, theta: Any) -> list[tuple[Any, Any]]:
        """(n, size) → per-row weights (n, a, b) and biases (n, b); works on JAX arrays."""
        out, i = [], 0
        n = theta.shape[0]
        for (a, b), _ in self.shapes:
            w = theta[:, i:i + a * b].reshape(n, a, b)
            i += a * b
            out.append((w, theta[:, i:i + b]))
            i += b
        return out

    def flatten(self, params: list[tuple[NDArray[np.float64], NDArray[np.float64]]]) -> NDArray[np.float64]:
        return np.concatenate([np.concatenate([np.ravel(w), np.ravel(b)]) for w, b in params])


def _init_theta(rng: np.random.Generator, layout: _Layout, g_init: float, g_max: float) -> NDArray[np.float64]:
    """Glorot hidden weights; the output bias sets g = g_init everywhere, its weights start small."""
    params = []
    for i, ((a, b), _) in enumerate(layout.shapes):
        last = i == len(layout.shapes) - 1
        w = rng.standard_normal((a, b)) * math.sqrt(1.0 / a) * (0.1 if last else 1.0)
        bias = np.full(b, math.log(g_init / (g_max - g_init))) if last else np.zeros(b)
        params.append((w, bias))
    return layout.flatten(params)


def constant_theta(layout_sizes: tuple[int, ...], g: float, g_max: float) -> NDArray[np.float64]:
    """The parameters of a network that asks for the loop gain ``g`` everywhere."""
    layout = _Layout(layout_sizes)
    params = [(np.zeros((a, b)), np.zeros(b)) for (a, b), _ in layout.shapes]
    params[-1] = (params[-1][0], np.full(1, math.log(g / (g_max - g))))
    return layout.flatten(params)


class _Evaluator:
    """The jitted population rollout: per-row parameters, worlds and noise → per-row costs."""

    def __init__(self, sizes: tuple[int, ...], g_max: float, consts: ControllerConstants, T: float,
                 weights: CostWeights) -> None:
        import jax

        self.layout = _Layout(sizes)
        self.consts, self.T, self.weights = consts, T, weights
        layout = self.layout

        def run(theta: Any, inp: dict[str, Any], z: Any, t_lb: Any) -> Any:
            gain = lambda p, x: mlp_gain_rows(p, x, g_max)  # noqa: E731
            tr = _scan_rollout(gain, layout.unflatten_rows(theta), inp, z, consts, T)
            return press_costs(tr[0], tr[4], tr[5], inp["r"], t_lb, weights, T, consts.f_min_N)

        self._run = jax.jit(run)
        self.compile_s = 0.0
        self._compiled: set[tuple[int, int]] = set()

    def __call__(self, theta_rows: NDArray[np.float64], worlds: Worlds, z: NDArray[np.float64]) -> tuple[
            NDArray[np.float64], ...]:
        """Costs and metrics (each (n,)) of ``worlds`` (n) run with ``theta_rows`` (n, size), noise (n, steps)."""
        import jax.numpy as jnp

        inp = {k: jnp.asarray(v) for k, v in _world_inputs(worlds, self.consts).items()}
        t_lb = jnp.asarray(worlds.travel_time_s(self.consts.f_min_N).astype(np.float32))
        key = (worlds.n, z.shape[1])
        t0 = time.perf_counter()
        out = self._run(jnp.asarray(theta_rows, dtype=jnp.float32), inp,
                        jnp.asarray(np.asarray(z, dtype=np.float32).T), t_lb)
        res = tuple(np.asarray(a, dtype=float) for a in out)
        if key not in self._compiled:
            self._compiled.add(key)
            self.compile_s += time.perf_counter() - t0
        return res


def _tile_worlds(worlds: Worlds, k: int) -> Worlds:
    arrs = {name: np.concatenate([a] * k) for name, a in worlds.arrays().items()}
    return Worlds(**arrs, period_s=worlds.period_s)


def _centered_ranks(x: NDArray[np.float64]) -> NDArray[np.float64]:
    ranks = np.empty(x.size)
    ranks[np.argsort(x, kind="stable")] = np.arange(x.size)
    return ranks / max(x.size - 1, 1) - 0.5


@dataclass
class ClosedLoopResult:
    """A trained policy and how training went.

    Attributes
    ----------
    policy : LearnedGainPolicy
    loss_history : array (iterations,)
        Mean loss of each update's population (fresh worlds every update).
    compile_s, run_s : float
        Wall time compiling the model and running the updates (and the evaluation) [s].
    evaluation : dict
        Held-out worlds: the policy against constant loop gains on the same worlds.
    setup_s : float
        Importing JAX and initialising its CPU backend [s] (once per process; not in the others).
    """

    policy: LearnedGainPolicy
    loss_history: NDArray[np.float64]
    compile_s: float
    run_s: float
    evaluation: dict[str, Any]
    setup_s: float = 0.0


def _steps(duration_s: float, period_s: float) -> int:
    return round(duration_s / period_s)


def train_closed_loop(config: ClosedLoopConfig | None = None, *, consts: ControllerConstants | None = None,
                      progress: ProgressFn | None = None) -> ClosedLoopResult:
    """Train the loop-gain network on the batched closed loop (evolution strategies).

    Parameters
    ----------
    config : ClosedLoopConfig
        Network, optimiser, world distribution and cost (defaults: ~15 s on two cores).
    consts : ControllerConstants
        The controller being trained for (default: the improved controller's defaults).
    progress : callable, optional
        ``(done, total, message)`` after every update.

    Returns
    -------
    ClosedLoopResult

    Notes
    -----
    Needs the ``train`` extra (JAX), imported here. Deterministic for a seed on one machine.
    """
    t_setup = time.perf_counter()
    import jax

    cpu = jax.devices("cpu")[0]  # the first call initialises the backend (seconds, once per process)
    setup_s = time.perf_counter() - t_setup
    cfg = config or ClosedLoopConfig()
    consts = consts or ControllerConstants()
    report = progress or no_progress
    t_start = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    sizes = (N_LEARNED_FEATURES, *cfg.hidden, 1)
    T = cfg.ranges.period_s
    steps = _steps(cfg.duration_s, T)
    ev = _Evaluator(sizes, cfg.g_max, consts, T, cfg.cost)
    layout = ev.layout
    theta = _init_theta(rng, layout, cfg.g_init, cfg.g_max)
    ref_theta = constant_theta(sizes, cfg.cost.reference_gain, cfg.g_max)
    # Adam on the ES gradient estimate.
    m = np.zeros_like(theta)
    v = np.zeros_like(theta)
    b1, b2, eps = 0.9, 0.999, 1e-8
    n_cand = 2 * cfg.pairs
    losses = []
    with jax.default_device(cpu):
        for it in range(cfg.iterations):
            worlds = sample_worlds(cfg.ranges, cfg.worlds, rng)
            z = rng.standard_normal((cfg.worlds, steps))
            noise = rng.standard_normal((cfg.pairs, layout.size))
            decay = cfg.final_fraction ** (it / max(cfg.iterations - 1, 1))
            sigma = cfg.sigma * decay
            cand = np.concatenate([theta + sigma * noise, theta - sigma * noise, ref_theta[None, :]])
            rows = np.repeat(cand, cfg.worlds, axis=0)  # candidate-major: row = c·worlds + w
            cost = ev(rows, _tile_worlds(worlds, n_cand + 1), np.tile(z, (n_cand + 1, 1)))[0]
            cost = cost.reshape(n_cand + 1, cfg.worlds)
            loss = aggregate_cost(cost[:-1], cost[-1], cfg.cost)
            if not np.all(np.isfinite(loss)):
                raise RuntimeError(f"closed-loop training diverged at update {it} (non-finite cost)")
            u = _centered_ranks(loss)
            grad = ((u[:cfg.pairs] - u[cfg.pairs:]) @ noise) / (n_cand * sigma)
            m = b1 * m + (1 - b1) * grad
            v = b2 * v + (1 - b2) * grad * grad
            step = cfg.learning_rate * decay
            theta = theta - step * (m / (1 - b1 ** (it + 1))) / (np.sqrt(v / (1 - b2 ** (it + 1))) + eps)
            losses.append(float(loss.mean()))
            report(it + 1, cfg.iterations, f"update {it + 1}/{cfg.iterations}  loss {losses[-1]:.3f}")
    train_s = time.perf_counter() - t_start
    final = layout.unflatten(theta)
    training = {
        "config": to_dict(cfg),
        "controller": asdict(consts),
        "method": ("evolution strategies: antithetic Gaussian perturbations, centred-rank fitness, Adam; "
                   "fresh worlds and noise every update, shared by the population"),
        "precision": "float32 model, float64 serving",
        "updates": cfg.iterations,
        "presses_simulated": cfg.iterations * cfg.rows,
        "train_s": train_s,
        "jax_setup_s": setup_s,
        "compile_s": ev.compile_s,
        "final_loss": losses[-1] if losses else None,
        "loss_history": losses,
        "jax_version": jax.__version__,
        "features": [n for n, _ in LEARNED_FEATURES],
    }
    policy = LearnedGainPolicy(weights=tuple(w for w, _ in final), biases=tuple(b for _, b in final),
                               g_max=cfg.g_max, training=training)
    evaluation = evaluate_against_constant(policy, cfg, consts=consts, evaluator=ev) if cfg.eval_worlds else {}
    policy = replace(policy, evaluation=evaluation)
    total = time.perf_counter() - t_start
    return ClosedLoopResult(policy=policy, loss_history=np.asarray(losses), compile_s=ev.compile_s,
                            run_s=total - ev.compile_s, evaluation=evaluation, setup_s=setup_s)


def evaluate_against_constant(policy: LearnedGainPolicy, config: ClosedLoopConfig, *,
                              consts: ControllerConstants | None = None,
                              constants: tuple[float, ...] = (0.15, 0.2, 0.3, 0.45, 0.6, 0.75, 0.9, 1.0),
                              seed_offset: int = 10_007, evaluator: _Evaluator | None = None) -> dict[str, Any]:
    """The policy against constant loop gains on held-out worlds of the training model.

    The worlds and noise come from ``config.seed + seed_offset`` (never a training draw). The
    best constant is the one of least loss (:func:`aggregate_cost`): the ablation the tests check.

    Returns
    -------
    dict
        ``policy`` and ``best_constant`` metric summaries, their losses, and every constant's loss.
    """
    consts = consts or ControllerConstants()
    sizes = policy.layer_sizes
    ev = evaluator or _Evaluator(sizes, policy.g_max, consts, config.ranges.period_s, config.cost)
    rng = np.random.default_rng(config.seed + seed_offset)
    T = config.ranges.period_s
    steps = _steps(config.duration_s, T)
    worlds = sample_worlds(config.ranges, config.eval_worlds, rng)
    z = rng.standard_normal((worlds.n, steps))
    thetas = [ev.layout.flatten([(np.asarray(w), np.asarray(b)) for w, b in zip(policy.weights, policy.biases,
                                                                               strict=True)])]
    gains = (config.cost.reference_gain, *(g for g in constants if g != config.cost.reference_gain))
    thetas += [constant_theta(sizes, g, policy.g_max) for g in gains]
    # Batch the candidates as a training update does when the shapes allow (no second compile).
    chunk = config.rows // worlds.n if config.rows % worlds.n == 0 else 1
    results = []
    for i in range(0, len(thetas), chunk):
        part = thetas[i:i + chunk]
        k = len(part)
        pad = chunk - k
        rows = np.repeat(np.stack(part + part[:1] * pad), worlds.n, axis=0)  # pad: keep the compiled shape
        out = ev(rows, _tile_worlds(worlds, chunk), np.tile(z, (chunk, 1)))
        for j in range(k):
            sl = slice(j * worlds.n, (j + 1) * worlds.n)
            results.append(tuple(a[sl] for a in out))
    reference = results[1][0]

    def summary(res: tuple[NDArray[np.float64], ...]) -> dict[str, float]:
        cost, ratio, os_, rms, share = res
        return {"loss": float(aggregate_cost(cost, reference, config.cost)),
                "mean_cost": float(cost.mean()), "median_settle_ratio": float(np.median(ratio)),
                "p90_settle_ratio": float(np.quantile(ratio, 0.9)), "worst_settle_ratio": float(ratio.max()),
                "worst_overshoot_N": float(os_.max()), "p90_overshoot_N": float(np.quantile(os_, 0.9)),
                "median_steady_rms_N": float(np.median(rms)), "p90_steady_rms_N": float(np.quantile(rms, 0.9)),
                "bound_share": float(share.mean()),
                "better_than_reference_share": float(np.mean(cost < reference))}

    pol = summary(results[0])
    consts_s = {f"{g:g}": summary(res) for g, res in zip(gains, results[1:], strict=True)}
    best_g = min(consts_s, key=lambda g: consts_s[g]["loss"])
    return {"worlds": worlds.n, "seed": config.seed + seed_offset, "duration_s": steps * T,
            "reference_gain": config.cost.reference_gain, "policy": pol, "best_constant_gain": float(best_g),
            "best_constant": consts_s[best_g], "constants": consts_s}


# ------------------------------------------------------------------------------------------
# Serving the trained policy in the model (validation, benchmarks)
# ------------------------------------------------------------------------------------------


def policy_params(policy: LearnedGainPolicy, *, float64: bool = False) -> list[Any]:
    """The policy's weights as JAX arrays (the parameters :func:`mlp_gain` takes): float32, as
    trained, or float64 for a double-precision :func:`rollout`."""
    import jax
    import jax.numpy as jnp

    dt = np.float64 if float64 else np.float32
    with jax.enable_x64(float64):
        return [(jnp.asarray(np.asarray(w, dtype=dt)), jnp.asarray(np.asarray(b, dtype=dt)))
                for w, b in zip(policy.weights, policy.biases, strict=True)]


def policy_gain_fn(policy: LearnedGainPolicy) -> GainFn:
    """``gain_fn`` of :func:`rollout` for a policy (with :func:`policy_params`)."""
    g_max = policy.g_max
    return lambda p, x: mlp_gain(p, x, g_max)
