"""Episode metrics (paper §III-C, DESIGN.md §4.4): how one press went, as a ``metrics.json`` record.

:func:`episode_metrics` turns one episode log into the fields of ``metrics.json``, computed on
the **true** contact force (what the person feels). Each record also carries
``force_source``: ``"true"`` on the simulator; ``"measured"`` on a real arm
(``backend="ur"``/``"franka"``), where the true force is unknown and every metric is computed
on the noisy MEASURED force instead.

This module is pure (numpy only): it knows nothing of robots, controllers or the loop.

Definitions (all times in s, forces in N)
-----------------------------------------
contact_time_s
    Time of the first sample whose true force is ≥ ``f_min_N``; ``None`` if never.
settling_time_s
    From contact until the true force stays within ±max(0.05·r, 0.5 N) of r for the rest of
    the run, measured at the samples: the time of the first sample of the final in-band stretch
    minus the contact time. The stretch is counted from contact (a stretch that began before
    contact starts at the contact sample). ``None`` (and ``settled = False``) if the last sample
    is out of band, the stretch does not dwell (below) or there is no contact.
settled
    The final in-band stretch *dwells*: it lasts at least ``SETTLE_DWELL_S`` = 1 s up to the end
    of the run. The rule at the samples: ``t[-1] − t[first] ≥ SETTLE_DWELL_S − T/2``, where
    ``t[first]`` is the stretch's first sample (as above), ``t[-1]`` the run's last sample and T
    the median sample period; the half period only absorbs the rounding of sample times k·T
    (at T = 10 ms the stretch spans 1.00 s, 101 samples). A press that merely ends in band (a
    limit cycle whose last swing happens to fall inside it) is not settled.
overshoot_N
    max(0, peak true force after contact − r); 0 without contact.
steady_state_rmse_N
    RMS of (true force − r) over the samples of the last 1 s (time > t_end − 1 s).
peak_force_N
    Largest true force of the episode.
retract_count
    Number of entries into RETRACT (a run that starts in RETRACT counts one).

Extensions of a record (after ``force_source``; filled by the grid, not by :func:`compute_metrics`)
-------------------------------------------------------------------------------------------------
t_lb_s
    The physical limit: time from contact to the band at full speed on the zone's instantaneous
    elastic law (:func:`adaptforce.evaluation.limits.press_lower_bound_s`); ``None`` on a real
    arm (the true law is unknown) or if the law never reaches the band.
settle_over_t_lb
    ``settling_time_s / t_lb_s``; ``None`` if unsettled, or ``t_lb_s`` is ``None`` or 0.
regulate_periods, cap_periods, floor_periods, clip_periods
    Control periods in REGULATE, and of those the ones in which the latency cap, the module's
    gain floor or its output clip, not the policy, set Kp (0 for a controller without them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError

#: Settling band: ±max(SETTLE_REL · r, SETTLE_ABS_N) around the reference (DESIGN.md §4.4).
SETTLE_REL = 0.05
SETTLE_ABS_N = 0.5
#: Window at the end of the run for the steady-state error (DESIGN.md §4.4).
STEADY_WINDOW_S = 1.0
#: The final in-band stretch must last this long [s] for the press to count as settled.
SETTLE_DWELL_S = 1.0

#: The fields of one metrics.json record, in order (DESIGN.md §4.4).
METRIC_FIELDS: tuple[str, ...] = (
    "controller",
    "zone",
    "modeled",
    "reference_N",
    "seed",
    "contact_time_s",
    "settling_time_s",
    "overshoot_N",
    "steady_state_rmse_N",
    "peak_force_N",
    "retract_count",
    "settled",
)

#: The fields of a metrics.json record as written: the DESIGN.md §4.4 fields, then
#: ``force_source`` (``"true"``: the simulator's true contact force; ``"measured"``: a real arm's
#: sensor reading, noise included, because nobody knows the true force there), then the
#: extensions: the physical limit ``t_lb_s`` and ``settle_over_t_lb``
#: (:mod:`adaptforce.evaluation.limits`; ``None`` on a real arm) and who set Kp in REGULATE:
#: ``regulate_periods`` and, of those, ``cap_periods`` (the latency cap), ``floor_periods``
#: (the module's gain floor) and ``clip_periods`` (the module's output clip).
RECORD_FIELDS: tuple[str, ...] = (
    *METRIC_FIELDS, "force_source",
    "t_lb_s", "settle_over_t_lb",
    "regulate_periods", "cap_periods", "floor_periods", "clip_periods",
)
#: The overrides of the policy's Kp counted per press (keys of ``override_periods``).
OVERRIDES: tuple[str, ...] = ("cap", "floor", "clip")


def settle_band_N(reference_N: float) -> float:
    """Half-width [N] of the settling band around ``reference_N``: max(0.05·r, 0.5 N)."""
    return max(SETTLE_REL * abs(float(reference_N)), SETTLE_ABS_N)


@dataclass(frozen=True)
class EpisodeMetrics:
    """How one press went, on the true force (DESIGN.md §4.4; see the module docstring)."""

    contact_time_s: float | None
    settling_time_s: float | None
    overshoot_N: float
    steady_state_rmse_N: float
    peak_force_N: float
    retract_count: int
    settled: bool

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class _LogLike(Protocol):
    """The arrays of an episode log the metrics read (an :class:`adaptforce.loop.EpisodeLog`)."""

    time_s: ArrayLike
    true_force_N: ArrayLike
    force_N: ArrayLike
    mode: ArrayLike


def _is_retract(mode: ArrayLike) -> NDArray[np.bool_]:
    """Boolean mask of samples in RETRACT, for a mode array of enums, names or values."""
    names = []
    for m in np.asarray(mode, dtype=object).ravel():
        name = getattr(m, "name", None)
        if name is None:
            name = getattr(m, "value", m)
        names.append(str(name).upper())
    return np.array([n == "RETRACT" or n.endswith(".RETRACT") for n in names], dtype=bool)


def compute_metrics(
    time_s: ArrayLike,
    force_N: ArrayLike,
    reference_N: float,
    f_min_N: float,
    *,
    retract: ArrayLike | None = None,
) -> EpisodeMetrics:
    """The metrics of one episode from its arrays (pure function; see the module docstring).

    Parameters
    ----------
    time_s : array (n,)
        Sample times [s], increasing.
    force_N : array (n,)
        True contact force [N] at those times; must be finite.
    reference_N : float
        The constant reference r [N] of the episode.
    f_min_N : float
        Contact threshold [N] (the controller's APPROACH → REGULATE gate).
    retract : bool array (n,), optional
        True where the controller was in RETRACT.

    Returns
    -------
    EpisodeMetrics
    """
    t = np.asarray(time_s, dtype=float).ravel()
    f = np.asarray(force_N, dtype=float).ravel()
    if t.shape != f.shape:
        raise ValueError(f"time_s and force_N differ in length ({t.size} vs {f.size})")
    if t.size == 0:
        raise ValueError("empty episode: no samples")
    if not np.all(np.isfinite(f)):
        raise ValueError("the true force has non-finite samples; metrics need the true force everywhere")
    r = float(reference_N)
    band = settle_band_N(r)

    in_contact = np.flatnonzero(f >= f_min_N)
    contact_i = int(in_contact[0]) if in_contact.size else None
    contact_t = float(t[contact_i]) if contact_i is not None else None

    settling: float | None = None
    if contact_i is not None and abs(f[-1] - r) <= band:
        out = np.flatnonzero(np.abs(f - r) > band)
        first_in = int(out[-1]) + 1 if out.size else 0  # start of the final in-band stretch
        settle_i = max(first_in, contact_i)
        period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        # Dwell: ending in band is not enough (a limit cycle's last swing may fall in it).
        if t[-1] - t[settle_i] >= SETTLE_DWELL_S - 0.5 * period:
            settling = float(t[settle_i] - t[contact_i])

    overshoot = max(0.0, float(np.max(f[contact_i:])) - r) if contact_i is not None else 0.0
    window = t > t[-1] - STEADY_WINDOW_S
    rmse = float(np.sqrt(np.mean((f[window] - r) ** 2)))

    retracts = 0
    if retract is not None:
        mask = np.asarray(retract, dtype=bool).ravel()
        if mask.shape != t.shape:
            raise ValueError(f"retract mask has {mask.size} samples, expected {t.size}")
        retracts = int(mask[0]) + int(np.count_nonzero(mask[1:] & ~mask[:-1]))

    return EpisodeMetrics(
        contact_time_s=contact_t,
        settling_time_s=settling,
        overshoot_N=overshoot,
        steady_state_rmse_N=rmse,
        peak_force_N=float(np.max(f)),
        retract_count=retracts,
        settled=settling is not None,
    )


def episode_metrics(log: _LogLike, reference_N: float, f_min_N: float, *, source: str = "true") -> EpisodeMetrics:
    """The metrics.json fields (DESIGN.md §4.4) of one episode log, on the true force.

    Parameters
    ----------
    log : EpisodeLog
        Any object with arrays ``time_s``, ``true_force_N`` and ``mode`` (an
        :class:`adaptforce.loop.EpisodeLog`).
    reference_N : float
        The episode's constant reference [N].
    f_min_N : float
        Contact threshold [N].
    source : {"true", "measured"}
        ``"measured"``: compute on the measured force ``log.force_N`` instead (a real arm, where
        the true force is unknown). Samples without a finite reading are left out.

    Raises
    ------
    InputError
        If ``source = "true"`` and the log has no true force (a real robot): the metrics are
        defined on the force the person feels, which only a simulator knows.
    """
    if source == "measured":
        t, f = np.asarray(log.time_s, dtype=float), np.asarray(log.force_N, dtype=float)
        ok = np.isfinite(t) & np.isfinite(f)
        if not np.any(ok):
            raise InputError("episode log has no finite force reading to compute metrics on")
        return compute_metrics(t[ok], f[ok], reference_N, f_min_N, retract=_is_retract(np.asarray(log.mode)[ok]))
    if source != "true":
        raise ValueError(f"source must be 'true' or 'measured', got {source!r}")
    true_f = np.asarray(log.true_force_N, dtype=float)
    if true_f.size and not np.all(np.isfinite(true_f)):
        raise InputError(
            "episode log has no true force (NaN samples); metrics.json is defined on the true "
            "contact force, which only the simulator knows"
        )
    return compute_metrics(log.time_s, true_f, reference_N, f_min_N, retract=_is_retract(log.mode))


def _round(v: float | None) -> float | None:
    # Sample times are k·period: 0.19000000000000006 is 0.19 s. Keep 9 decimals (1 ns, 1 nN).
    return None if v is None else round(float(v), 9)


def settle_over_t_lb(settling_time_s: float | None, t_lb_s: float | None) -> float | None:
    """Settling time over the physical limit t_lb (≥ 1 up to sampling); ``None`` if the press did
    not settle or the bound is unknown, NaN or 0 (contact already in band: no ratio)."""
    if settling_time_s is None or t_lb_s is None or not (math.isfinite(t_lb_s) and t_lb_s > 0.0):
        return None
    return float(settling_time_s) / float(t_lb_s)


def metrics_record(controller: str, zone: str, modeled: bool, reference_N: float, seed: int, m: EpisodeMetrics,
                   *, force_source: str, t_lb_s: float | None = None, regulate_periods: int = 0,
                   override_periods: Mapping[str, int] | None = None) -> dict[str, Any]:
    """One ``metrics.json`` record (the fields of :data:`RECORD_FIELDS`, in order).

    Times and forces are rounded to 9 decimals (1 ns, 1 nN), so that a sample time k·period
    reads as the time it is.

    Parameters
    ----------
    t_lb_s : float, optional
        The press's physical limit [s] (:func:`~adaptforce.evaluation.limits.press_lower_bound_s`);
        ``None`` where the true tissue law is unknown (a real arm). A NaN (band unreachable on
        the law) is written as ``None``.
    regulate_periods : int
        Control periods the controller spent in REGULATE.
    override_periods : mapping {"cap", "floor", "clip"} → int, optional
        Of those, the periods in which the latency cap, the module's gain floor or its output
        clip set Kp rather than the policy (missing keys: 0).
    """
    overrides = override_periods or {}
    t_lb = None if t_lb_s is None or not math.isfinite(t_lb_s) else float(t_lb_s)
    ratio = settle_over_t_lb(m.settling_time_s if m.settled else None, t_lb)
    return {
        "controller": controller, "zone": zone, "modeled": bool(modeled),
        "reference_N": reference_N, "seed": seed,
        "contact_time_s": _round(m.contact_time_s), "settling_time_s": _round(m.settling_time_s),
        "overshoot_N": _round(m.overshoot_N), "steady_state_rmse_N": _round(m.steady_state_rmse_N),
        "peak_force_N": _round(m.peak_force_N), "retract_count": int(m.retract_count),
        "settled": bool(m.settled), "force_source": force_source,
        "t_lb_s": _round(t_lb), "settle_over_t_lb": _round(ratio),
        "regulate_periods": int(regulate_periods),
        **{f"{k}_periods": int(overrides.get(k, 0)) for k in OVERRIDES},
    }
