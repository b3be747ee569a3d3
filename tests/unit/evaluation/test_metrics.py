"""evaluation.metrics: episode metrics (DESIGN.md §4.4) against hand-computed answers on synthetic logs."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from adaptforce.errors import InputError
from adaptforce.evaluation.metrics import (
    METRIC_FIELDS,
    RECORD_FIELDS,
    SETTLE_DWELL_S,
    compute_metrics,
    episode_metrics,
    metrics_record,
    settle_band_N,
)


@dataclass
class FakeLog:
    """The three arrays episode_metrics reads, as an EpisodeLog carries them."""

    time_s: np.ndarray
    true_force_N: np.ndarray
    mode: list = field(default_factory=list)
    force_N: np.ndarray | None = None


DT = 1e-3  # sample period of the synthetic logs [s]


def first_order(r: float, tau: float, t0: float, duration: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """F(t) = r·(1 − exp(−(t − t0)/τ)) for t ≥ t0, else 0."""
    t = np.arange(0.0, duration + DT / 2, DT)
    f = np.where(t >= t0, r * (1.0 - np.exp(-(t - t0) / tau)), 0.0)
    return t, f


def test_band_is_five_percent_or_half_a_newton() -> None:
    assert settle_band_N(20.0) == pytest.approx(1.0)
    assert settle_band_N(5.0) == pytest.approx(0.5)  # 0.25 N < 0.5 N floor
    assert settle_band_N(10.0) == pytest.approx(0.5)


@pytest.mark.parametrize(("r", "tau"), [(10.0, 0.1), (20.0, 0.25), (5.0, 0.05)])
def test_first_order_settling_time_matches_closed_form(r: float, tau: float) -> None:
    f_min, t0 = 0.5, 0.3
    t, f = first_order(r, tau, t0)
    m = compute_metrics(t, f, r, f_min)
    band = settle_band_N(r)
    # Contact when r(1 − e^{−s/τ}) = f_min, band entry when r·e^{−s/τ} = band:
    t_contact = t0 - tau * math.log(1.0 - f_min / r)
    settle = tau * math.log((r - f_min) / band)
    # Both instants are taken at the next sample: each is late by less than one sample.
    assert m.contact_time_s == pytest.approx(t_contact, abs=DT)
    assert m.settling_time_s == pytest.approx(settle, abs=2 * DT)
    assert m.settled
    assert m.overshoot_N == 0.0  # a first-order response never exceeds r
    # Over the last second the error r·e^{−(t−t0)/τ} is at most its value at the window start.
    assert m.steady_state_rmse_N <= r * math.exp(-(5.0 - 1.0 - t0) / tau)
    assert m.peak_force_N == pytest.approx(r * (1 - math.exp(-(5.0 - t0) / tau)), abs=1e-9)
    assert m.retract_count == 0


def test_second_order_overshoot_matches_closed_form() -> None:
    r, zeta, wn, t0 = 10.0, 0.3, 20.0, 0.2
    t = np.arange(0.0, 5.0, 1e-4)
    s = np.clip(t - t0, 0.0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    f = r * (1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * s)))
    m = compute_metrics(t, f, r, 0.5)
    # Peak overshoot of an underdamped second-order step: r·exp(−πζ/√(1−ζ²)). Sampling at
    # 1e-4 s misses the peak by at most r·wn²·dt²/8 ≈ 5e-7 N; 1e-4 N is ample.
    expected = r * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert m.overshoot_N == pytest.approx(expected, abs=1e-4)
    assert m.peak_force_N == pytest.approx(r + expected, abs=1e-4)
    # The envelope r·e^{−ζωn s}/√(1−ζ²) bounds the error; it enters the 0.5 N band at
    # s = ln(r/(0.5·√(1−ζ²)))/(ζωn). The response settles no later than that.
    bound = math.log(r / (0.5 * math.sqrt(1 - zeta**2))) / (zeta * wn)
    assert m.settled and 0.0 < m.settling_time_s <= bound + 1e-3


def test_steady_state_rmse_of_a_sine_ripple() -> None:
    # r + A·sin(2π·5·t) sampled at 1 kHz: the last 1 s holds 1000 samples = 5 whole periods,
    # whose mean square is exactly A²/2 (up to float rounding).
    r, amp = 10.0, 0.3
    t = np.arange(0, 3000) * DT
    f = r + amp * np.sin(2 * math.pi * 5.0 * t)
    m = compute_metrics(t, f, r, 0.5)
    assert m.steady_state_rmse_N == pytest.approx(amp / math.sqrt(2), rel=1e-9)
    assert m.overshoot_N == pytest.approx(amp, abs=1e-6)
    assert m.contact_time_s == 0.0 and m.settling_time_s == 0.0  # in band from the first sample


def test_settling_restarts_after_a_late_excursion() -> None:
    t, f = first_order(10.0, 0.05, 0.1)
    f = f.copy()
    kick = (t >= 2.0) & (t < 2.2)
    f[kick] += 2.0  # out of the 0.5 N band for 0.2 s
    m = compute_metrics(t, f, 10.0, 0.5)
    contact = m.contact_time_s
    assert m.settled
    # The final in-band stretch starts at the first sample at t ≥ 2.2 s.
    assert m.settling_time_s == pytest.approx(2.2 - contact, abs=DT + 1e-12)
    assert m.overshoot_N == pytest.approx(2.0, abs=1e-6)


def test_never_settled_is_null_and_false() -> None:
    t, f = first_order(10.0, 0.05, 0.1)
    f = f + np.where(t > 4.9, 3.0, 0.0)  # ends out of band
    m = compute_metrics(t, f, 10.0, 0.5)
    assert m.settling_time_s is None and not m.settled


def test_no_contact() -> None:
    t = np.arange(0, 1000) * DT
    f = np.full_like(t, 0.2)  # below f_min everywhere
    m = compute_metrics(t, f, 5.0, 0.5)
    assert m.contact_time_s is None
    assert m.settling_time_s is None and not m.settled
    assert m.overshoot_N == 0.0
    assert m.steady_state_rmse_N == pytest.approx(4.8)
    assert m.peak_force_N == pytest.approx(0.2)


def test_retract_count_from_mode_log() -> None:
    t, f = first_order(10.0, 0.05, 0.1, duration=1.0)
    modes = ["APPROACH"] * 100 + ["REGULATE"] * 200 + ["RETRACT"] * 50 + ["REGULATE"] * 300
    modes += ["RETRACT"] * 20
    modes += ["STOP"] * (t.size - len(modes))
    log = FakeLog(time_s=t, true_force_N=f, mode=modes)
    assert episode_metrics(log, 10.0, 0.5).retract_count == 2


def test_retract_count_accepts_enum_modes() -> None:
    import enum

    class Mode(enum.Enum):
        APPROACH = 1
        REGULATE = 2
        RETRACT = 3

    t = np.arange(0, 6) * 0.01
    log = FakeLog(t, np.full(6, 1.0), [Mode.RETRACT, Mode.APPROACH, Mode.REGULATE, Mode.RETRACT, Mode.RETRACT,
                                      Mode.REGULATE])
    assert episode_metrics(log, 1.0, 0.5).retract_count == 2  # starting in RETRACT counts


def test_metrics_refuse_a_log_without_true_force() -> None:
    t = np.arange(0, 10) * 0.01
    log = FakeLog(t, np.full(10, np.nan), ["REGULATE"] * 10)
    with pytest.raises(InputError, match="true force"):
        episode_metrics(log, 5.0, 0.5)


# -- the dwell: a press is settled only if its final in-band stretch lasts SETTLE_DWELL_S ---------------


def test_a_limit_cycle_ending_in_band_is_not_settled() -> None:
    # ±2 N oscillation (four times the 0.5 N band) at 2 Hz until t = 4.5 s, then exactly r: the last
    # 0.5 s are in band, half the 1 s dwell. The old rule ("ends in band") called this settled at 4.5 s.
    r = 10.0
    t = np.arange(0, 5001) * DT
    f = np.where(t < 4.5, r + 2.0 * np.sin(2 * math.pi * 2.0 * t), r)
    m = compute_metrics(t, f, r, 0.5)
    assert abs(f[-1] - r) <= settle_band_N(r) and m.contact_time_s == 0.0
    assert not m.settled and m.settling_time_s is None


@pytest.mark.parametrize(("in_band_samples", "settled"), [(1001, True), (1000, False)])
def test_settled_with_exactly_the_dwell(in_band_samples: int, settled: bool) -> None:
    # 3 s at 1 kHz, out of band (r − 3 N) until the last `in_band_samples` samples, then r. 1001 samples
    # span exactly 1.000 s (the dwell); 1000 span 0.999 s = dwell − one period, below dwell − T/2.
    r, n = 10.0, 3001
    t = np.arange(0, n) * DT
    f = np.full(n, r - 3.0)
    f[n - in_band_samples:] = r
    m = compute_metrics(t, f, r, 0.5)
    assert SETTLE_DWELL_S == 1.0
    assert m.settled is settled
    if settled:
        # Settling time unchanged by the dwell: first in-band sample (t = 2.0 s) minus contact (t = 0).
        assert m.settling_time_s == pytest.approx(2.0, abs=1e-12)
    else:
        assert m.settling_time_s is None


def test_dwell_counts_from_contact() -> None:
    # In band before contact does not count: r = 1 N with f_min = 0.9 N, band 0.5 N. The force sits at
    # 0.6 N (in band, below contact) until t = 1.5 s, then at r: contact at 1.5 s leaves 0.5 s of dwell.
    t = np.arange(0, 2001) * DT
    f = np.where(t < 1.5, 0.6, 1.0)
    m = compute_metrics(t, f, 1.0, 0.9)
    assert m.contact_time_s == pytest.approx(1.5, abs=DT) and not m.settled


# -- one metrics.json record --------------------------------------------------------------------------


def test_record_has_the_fields_in_order_and_the_ratio() -> None:
    t, f = first_order(10.0, 0.1, 0.3)
    m = compute_metrics(t, f, 10.0, 0.5)
    rec = metrics_record("module", "soft", True, 10.0, 0, m, force_source="true", t_lb_s=0.2,
                         regulate_periods=400, override_periods={"cap": 30, "clip": 2})
    assert tuple(rec) == RECORD_FIELDS and RECORD_FIELDS[: len(METRIC_FIELDS)] == METRIC_FIELDS
    assert rec["t_lb_s"] == 0.2
    assert rec["settle_over_t_lb"] == pytest.approx(rec["settling_time_s"] / 0.2, abs=1e-8)
    assert (rec["regulate_periods"], rec["cap_periods"], rec["floor_periods"], rec["clip_periods"]) == (400, 30, 0, 2)


@pytest.mark.parametrize("t_lb", [None, 0.0, math.nan])
def test_record_ratio_is_null_without_a_positive_bound(t_lb: float | None) -> None:
    t, f = first_order(10.0, 0.1, 0.3)
    rec = metrics_record("module", "soft", True, 10.0, 0, compute_metrics(t, f, 10.0, 0.5), force_source="true",
                         t_lb_s=t_lb)
    assert rec["settled"] and rec["settle_over_t_lb"] is None
    assert rec["t_lb_s"] == (0.0 if t_lb == 0.0 else None)  # NaN (unreachable) is written as null
    assert rec["regulate_periods"] == rec["cap_periods"] == 0


def test_record_ratio_is_null_when_unsettled() -> None:
    t, f = first_order(10.0, 0.05, 0.1)
    m = compute_metrics(t, f + np.where(t > 4.9, 3.0, 0.0), 10.0, 0.5)
    rec = metrics_record("module", "soft", True, 10.0, 0, m, force_source="true", t_lb_s=0.2)
    assert not rec["settled"] and rec["settle_over_t_lb"] is None and rec["t_lb_s"] == 0.2
