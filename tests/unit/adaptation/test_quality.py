"""adaptation.quality: evaluate_fit's per-zone R², MAE and worst point."""

from __future__ import annotations

import numpy as np
import pytest

from adaptforce.adaptation.quality import evaluate_fit

# JAX is needed by the ``trained`` fixture only, which fails (never skips) without it.


def test_evaluate_fit_per_zone(trained) -> None:
    m, ds = trained.module, trained.dataset
    fits = evaluate_fit(m, ds)
    assert [f.zone for f in fits] == list(ds.zones)
    pred = m.predict(ds.features[:, 0], ds.features[:, 1], ds.features[:, 2])
    for z, f in enumerate(fits):
        rows = ds.zone_index == z
        y, p = ds.kp[rows], pred[rows]
        assert f.n_rows == rows.sum()
        assert f.mae == pytest.approx(np.mean(np.abs(p - y)), rel=1e-12)
        assert f.r2 == pytest.approx(1 - np.sum((p - y) ** 2) / np.sum((y - y.mean()) ** 2), rel=1e-12)
        assert abs(f.worst.error) == pytest.approx(np.max(np.abs(p - y)), rel=1e-12)
        assert f.worst.kp_pred == pytest.approx(m.predict(f.worst.reference_N, f.worst.force_N, f.worst.stiffness_N_m))
