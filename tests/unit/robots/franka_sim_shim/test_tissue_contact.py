"""The franky-sim shim's tissue force law, against closed forms (no franky needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adaptforce.config import ForceModel, PronyTerm, SensorConfig, SurfaceMotion, ZoneConfig
from adaptforce.robots.franka_sim_shim import TissueContact

ZONE = ZoneConfig(name="z", force_model=ForceModel(a=1.0, b=-165.0, c=-1.0),
                  relaxation=(PronyTerm(g=0.25, tau_s=0.5), PronyTerm(g=0.1, tau_s=0.05)))
QUIET = SensorConfig(noise_std_N=0.0, bias_N=0.0, delay_steps=0)


def test_step_and_hold_relaxes_like_fung():
    # A press to depth x in one tick, then held: F(t) = f_e(x)·(g∞ + Σ g_i·exp(−t/τ_i)).
    dt, x = 0.001, 0.01
    tc = TissueContact(ZONE, QUIET, dt_s=dt)
    fe = math.exp(165.0 * x) - 1.0
    forces = np.array([tc.step(x) for _ in range(2000)])
    t = np.arange(2000) * dt  # the first tick carries the whole step: t = 0 there
    expected = fe * (ZONE.g_inf + 0.25 * np.exp(-t / 0.5) + 0.1 * np.exp(-t / 0.05))
    # The Prony recursion is exact for a piecewise-linear f_e; the step happens within one tick,
    # which the recursion treats as a ramp over that tick: error O(dt/τ_min) = 2 % of g_i·f_e.
    np.testing.assert_allclose(forces, expected, rtol=0, atol=0.02 * 0.1 * fe + 1e-12)
    assert forces[-1] == pytest.approx(fe * (ZONE.g_inf + 0.25 * math.exp(-1.999 / 0.5)), rel=1e-3)


def test_no_force_out_of_contact_and_never_pulling():
    tc = TissueContact(ZONE, QUIET)
    assert tc.step(-0.001) == 0.0
    tc.step(0.01)
    # A fast release: the relaxation terms would pull; contact is unilateral.
    assert tc.step(0.0) == 0.0 and tc.step(-0.002) == 0.0


def test_reading_is_delayed_and_biased():
    sensor = SensorConfig(noise_std_N=0.0, bias_N=0.5, delay_steps=2)  # 2 periods of 10 ms = 20 ticks
    tc = TissueContact(ZoneConfig(name="z", force_model=ForceModel(a=1.0, b=-165.0, c=-1.0)), sensor,
                       dt_s=0.001, period_s=0.01)
    readings = []
    for _ in range(40):
        tc.step(0.005)
        readings.append(tc.reading())
    fe = math.exp(165.0 * 0.005) - 1.0
    assert readings[19] == pytest.approx(0.5)  # still the pre-contact force, plus bias
    assert readings[20] == pytest.approx(fe + 0.5)


def test_noise_has_the_configured_spread_and_is_seeded():
    sensor = SensorConfig(noise_std_N=0.2, bias_N=0.0, delay_steps=0)
    a = TissueContact(ZONE, sensor, seed=3)
    b = TissueContact(ZONE, sensor, seed=3)
    ra = np.array([a.reading() for _ in range(4000)])
    rb = np.array([b.reading() for _ in range(4000)])
    np.testing.assert_array_equal(ra, rb)
    # Sample std of 4000 normals: relative standard error 1/sqrt(2·4000) ≈ 1.1 %; allow 5 %.
    assert ra.std() == pytest.approx(0.2, rel=0.05)


def test_surface_motion_offset():
    zone = ZoneConfig(name="z", force_model=ForceModel(a=1.0, b=-165.0, c=-1.0),
                      surface_motion=SurfaceMotion(amplitude_m=0.0002, frequency_Hz=0.5))
    tc = TissueContact(zone, QUIET, seed=1)
    offs = np.array([tc.surface_offset_m(t) for t in np.linspace(0.0, 2.0, 2001)])  # one full period
    assert offs.max() == pytest.approx(0.0002, rel=1e-4) and offs.min() == pytest.approx(-0.0002, rel=1e-4)
