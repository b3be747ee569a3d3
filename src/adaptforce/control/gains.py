"""Gain policies: where the controller's Kp [m/(N·s)] comes from.

A gain policy maps the reference force r [N], the measured force f [N] and the stiffness
estimate ŝ [N/m] to Kp. The controller consumes any object with that method
(:class:`GainPolicy`); the learned module and the value-iteration table are consumed through
the small protocols below, so this module imports neither :mod:`adaptforce.adaptation` nor
:mod:`adaptforce.value_iteration`. Turning a ``--gain`` text into a policy is pipeline work
(:func:`adaptforce.pipeline.gains.gain_from_spec`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InputError


class KpPredictor(Protocol):
    """Anything that predicts Kp from [r, f, ŝ], such as :class:`adaptforce.adaptation.AdaptationModule`."""

    def predict(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float: ...


class _ExponentialLaw(Protocol):
    a: float
    b: float
    c: float


class PolicyTable(Protocol):
    """The part of :class:`adaptforce.value_iteration.PolicySet` that :class:`TabularGain` reads."""

    zones: Sequence[str]
    models: Sequence[_ExponentialLaw]
    x_m: np.ndarray
    references_N: np.ndarray
    kp: np.ndarray

    def zone_index(self, zone: int | str) -> int: ...


@runtime_checkable
class GainPolicy(Protocol):
    """Kp [m/(N·s)] from the reference [N], the measured force [N] and the stiffness [N/m]."""

    def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float: ...


@dataclass(slots=True)
class GainState:
    """What the controller knows in one REGULATE period: the input of a state-aware gain policy.

    Attributes
    ----------
    reference_N, force_N : float
        Reference r and measured force f [N].
    stiffness_N_m, stiffness_upper_N_m : float
        The detector's estimate ŝ and its upper confidence bound [N/m].
    pending_m : float
        Depth still in flight [m]: made since the force reading was taken, or commanded and not
        yet realised (:class:`~adaptforce.control.prediction.MotionPredictor`).
    predicted_force_N : float
        f + ŝ·pending_m: the force once the motion in flight has arrived [N].
    period_s, latency_s : float
        Nominal control period T and total loop latency T_d [s].
    velocity_m_s : float
        The previous period's velocity command [m/s].
    """

    reference_N: float
    force_N: float
    stiffness_N_m: float
    stiffness_upper_N_m: float
    pending_m: float
    predicted_force_N: float
    period_s: float
    latency_s: float
    velocity_m_s: float


@runtime_checkable
class StateGainPolicy(Protocol):
    """A gain policy that reads the whole :class:`GainState` (the delay state included).

    The controller calls :meth:`kp_state` instead of ``kp`` when a policy has it.
    """

    def kp_state(self, state: GainState) -> float: ...


@dataclass(frozen=True)
class SmithGain:
    """An analytic Smith predictor on force: a deadbeat step on the predicted error, with a margin.

    Kp = κ/(ŝ·T). Used with ``error_prediction = true`` (the P term then acts on
    r − f_pred, f_pred = f + ŝ·pending: the force once the motion in flight has arrived), the
    predicted error shrinks by the fraction κ per period on a tissue of stiffness ŝ — the delay
    no longer limits the gain, the model's accuracy does. κ = 1 is deadbeat; smaller κ leaves
    margin for an over- or under-estimated ŝ and for delay the model does not know.

    Parameters
    ----------
    margin : float
        κ, in (0, 2): the predicted loop is unstable from κ·s/ŝ = 2 on.
    """

    margin: float
    #: A deadbeat gain on the measured error would oscillate behind the delay: the controller
    #: turns ``error_prediction`` on for this policy.
    predicts_error = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin) and 0.0 < self.margin < 2.0):
            raise InputError(f"Smith margin must lie in (0, 2), got {self.margin!r}")

    def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float:
        # Without the delay state: the period is unknown here, so no gain (the controller
        # always calls kp_state, which knows it).
        raise InputError("SmithGain needs the controller's state: use it in a HybridController")

    def kp_state(self, state: GainState) -> float:
        return self.margin / (state.stiffness_N_m * state.period_s)

    def __str__(self) -> str:
        return f"smith:{self.margin:g}"


@dataclass(frozen=True)
class FixedGain:
    """A constant gain (the classic PI force controller's P part).

    Parameters
    ----------
    kp_m_per_N_s : float
        Kp [m/(N·s)], ≥ 0.
    """

    kp_m_per_N_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.kp_m_per_N_s) and self.kp_m_per_N_s >= 0):
            raise InputError(f"fixed gain must be a finite number >= 0, got {self.kp_m_per_N_s!r}")

    def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float:
        return self.kp_m_per_N_s

    def __str__(self) -> str:
        return f"fixed:{self.kp_m_per_N_s:g}"


@dataclass(frozen=True)
class StiffnessScheduledGain:
    """Analytic stiffness scheduling ``Kp = 1/(T·ŝ)``: a first-order force response of time T.

    With force rate = s·v and v = Kp·e, ``Kp = 1/(T·s)`` makes ė = −e/T on a delay-free robot.

    Parameters
    ----------
    time_constant_s : float
        T [s], > 0.
    """

    time_constant_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_constant_s) and self.time_constant_s > 0):
            raise InputError(f"time constant must be > 0, got {self.time_constant_s!r}")

    def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float:
        return 1.0 / (self.time_constant_s * stiffness_N_m)

    def __str__(self) -> str:
        return f"scheduled:{self.time_constant_s:g}"


class ModuleGain:
    """The adaptation module (paper §II-D): Kp from the network on [r, f, ŝ].

    Parameters
    ----------
    module
        Any object with ``predict(reference_N, force_N, stiffness_N_m) -> float``, such as
        :class:`adaptforce.adaptation.AdaptationModule`.
    guarded : bool
        Serve the module through ``module.predict_guarded`` when it has one (default): inputs
        clamped to the training support at the same loop gain Kp·ŝ, and a floor that keeps Kp
        above 0 away from the reference (see
        :meth:`adaptforce.adaptation.AdaptationModule.predict_guarded`). ``False``: the raw
        network, which outside its training data extrapolates, down to Kp = 0 (a stall).
    """

    def __init__(self, module: KpPredictor, *, guarded: bool = True) -> None:
        if not callable(getattr(module, "predict", None)):
            raise InputError(f"{type(module).__name__} has no predict(reference_N, force_N, stiffness_N_m)")
        self.module = module
        guard = getattr(module, "predict_guarded", None) if guarded else None
        self.guarded = callable(guard)
        self._predict = guard if callable(guard) else module.predict
        source = getattr(module, "predict_guarded_source", None) if self.guarded else None
        self._source = source if callable(source) else None
        lo, hi = getattr(module, "kp_min", None), getattr(module, "kp_max", None)
        self._clip = (float(lo), float(hi)) if isinstance(lo, int | float) and isinstance(hi, int | float) else None

    def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float:
        return float(self._predict(reference_N, force_N, stiffness_N_m))

    def kp_source(self, reference_N: float, force_N: float, stiffness_N_m: float) -> tuple[float, str | None]:
        """Kp [m/(N·s)] and what set it besides the network: None, ``"floor"`` or ``"clip"``.

        The raw network (``guarded=False``) is clipped to its trained Kp range by ``predict``:
        an output at either end of it counts as a clip.
        """
        if self._source is not None:
            kp, source = self._source(reference_N, force_N, stiffness_N_m)
            return float(kp), source
        kp = float(self._predict(reference_N, force_N, stiffness_N_m))
        clip = self._clip
        return kp, ("clip" if clip is not None and (kp <= clip[0] or kp >= clip[1]) else None)

    def __str__(self) -> str:
        return "module"


class TabularGain:
    """The value-iteration policy itself, looked up through the zone's tissue model.

    The depth is inferred from the measured force by the model (x = f⁻¹(f)), then Kp(r, x) is
    interpolated bilinearly in the policy table (:meth:`PolicySet.lookup_kp`). With the true
    model this is the oracle of the paper's approach. The stiffness argument is not used.

    Parameters
    ----------
    policy_set : PolicySet
    zone : int or str
        The zone whose policies (and tissue model) to use.
    """

    def __init__(self, policy_set: PolicyTable, zone: int | str) -> None:
        self.policy_set = policy_set
        self.zone_index = policy_set.zone_index(zone)
        self.zone = policy_set.zones[self.zone_index]
        m = policy_set.models[self.zone_index]
        self._a, self._b, self._c = float(m.a), float(m.b), float(m.c)
        self._x = [float(v) for v in policy_set.x_m]
        self._refs = [float(v) for v in policy_set.references_N]
        self._table = [[float(v) for v in row] for row in policy_set.kp[self.zone_index]]
        self._row_r: float | None = None
        self._row: list[float] = []

    def _row_for(self, r: float) -> list[float]:
        # Interpolating a whole row once per reference keeps the per-period cost to one bisect.
        if r != self._row_r:
            refs = self._refs
            if len(refs) == 1 or r <= refs[0]:
                row = self._table[0]
            elif r >= refs[-1]:
                row = self._table[-1]
            else:
                i = bisect.bisect_right(refs, r) - 1
                w = (r - refs[i]) / (refs[i + 1] - refs[i])
                row = [(1 - w) * a + w * b for a, b in zip(self._table[i], self._table[i + 1], strict=True)]
            self._row_r, self._row = r, row
        return self._row

    def depth_m(self, force_N: float) -> float:
        """Model depth [m] at force ``force_N`` (0 where the model gives no positive depth)."""
        ratio = (force_N - self._c) / self._a
        if not ratio > 0:
            return 0.0
        x = -math.log(ratio) / self._b
        return x if x > 0 else 0.0

    def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float:
        row = self._row_for(reference_N)
        xs = self._x
        x = self.depth_m(force_N)
        if x <= xs[0]:
            return row[0]
        if x >= xs[-1]:
            return row[-1]
        j = bisect.bisect_right(xs, x) - 1
        u = (x - xs[j]) / (xs[j + 1] - xs[j])
        return (1 - u) * row[j] + u * row[j + 1]

    def __str__(self) -> str:
        return f"tabular:{self.zone}"
