"""`adaptforce train` as a user runs it: policies.npz in, module.json + figures + summary out."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from adaptforce.tissue import TissueModel


def _policies(path: Path) -> Path:
    """Value-iteration policies of the default arm's three modeled zones on a coarse grid
    (81 depths × 100 gains, 4 references: well under a second), one reference per zone marked
    unconverged to check that it is skipped."""
    from adaptforce.config import from_mapping
    from adaptforce.tissue import ZoneModel
    from adaptforce.value_iteration import SolveConfig, solve_policies

    zones = [
        ZoneModel("forearm_volar", TissueModel(1.0, -165.0, -1.0)),
        ZoneModel("forearm_dorsal", TissueModel(1.5, -220.0, -1.5)),
        ZoneModel("upper_arm", TissueModel(0.8, -175.0, -0.8)),
    ]
    cfg = from_mapping(SolveConfig, {"grid": {"x_points": 81, "kp_points": 100},
                                     "solver": {"references_N": [5.0, 10.0, 15.0, 20.0]}})
    ps = solve_policies(zones, cfg)
    assert ps.kp.shape == (3, 4, 81) and ps.converged.all()
    converged = ps.converged.copy()
    converged[:, 3] = False  # one per zone: the leave-one-zone-out runs have equal shapes, compile once
    return dataclasses.replace(ps, converged=converged).save(path)


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "adaptforce.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=300,
        env={"COLUMNS": "160", "PATH": "/usr/bin:/bin", "HOME": str(cwd)},
    )


@pytest.mark.slow
def test_train_writes_module_figures_and_summary(tmp_path: Path) -> None:
    # Without the 'train' extra, `train` exits non-zero with a message naming it: this test
    # fails then, never skips.
    pol = _policies(tmp_path / "policies.npz")
    cfg = tmp_path / "train.toml"
    cfg.write_text("learning_rate = 3e-3\nbatch_size = 32\n")
    proc = _run("train", str(pol), "--out", "out/module.json", "--config", str(cfg), "--epochs", "3",
                "--hidden", "6,3", "--seed", "2", "--lozo", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out"
    doc = json.loads((out / "module.json").read_text())
    assert doc["schema_version"] == 1
    settings = doc["training"]["settings"]
    assert (settings["epochs"], settings["seed"], settings["batch_size"], settings["learning_rate"]) == (3, 2, 32, 3e-3)
    assert doc["training"]["n_rows"] == 9 * 81  # 12 policies, 3 unconverged skipped
    assert len(doc["training"]["skipped_policies"]) == 3
    assert [z["zone"] for z in doc["evaluation"]["zones"]] == ["forearm_volar", "forearm_dorsal", "upper_arm"]
    assert len(doc["evaluation"]["leave_one_zone_out"]) == 3
    for name in ("module_train_loss.png", "module_train_kp.png", "module_train_lozo.png"):
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert "Leave-one-zone-out" in proc.stdout and "forearm_dorsal" in proc.stdout
    assert "module.json" in proc.stdout

    # The module it wrote loads and predicts without JAX in the process.
    code = (
        "import sys; from adaptforce.adaptation import AdaptationModule as M; "
        "m = M.load('out/module.json'); k = m.predict(10.0, 5.0, 2000.0); "
        "assert 'jax' not in sys.modules, 'jax imported'; print(k)"
    )
    check = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr
    assert doc["kp_range_m_N_s"][0] <= float(check.stdout) <= doc["kp_range_m_N_s"][1]


def test_train_bad_inputs_are_one_line_errors(tmp_path: Path, monkeypatch, capsys) -> None:
    # In-process (the same entry point as the console script) to keep this fast.
    from adaptforce.cli import main

    pol = _policies(tmp_path / "policies.npz")
    with np.load(pol) as npz:
        np.savez(tmp_path / "broken.npz", **{k: npz[k] for k in npz.files if k != "kp"})
    (tmp_path / "bad.toml").write_text("hiden = [6, 3]\n")
    monkeypatch.chdir(tmp_path)
    cases = [
        (("train", "missing.npz", "--out", "m.json"), "missing.npz: policies.npz not found"),
        (("train", "broken.npz", "--out", "m.json"), "missing arrays: kp"),
        (("train", str(pol), "--out", "m.json", "--hidden", "6,x"), "--hidden '6,x'"),
        (("train", str(pol), "--out", "m.json", "--epochs", "0"), "epochs = 0 is out of range"),
        (("train", str(pol), "--out", "m.json", "--config", "bad.toml"), "bad.toml: unknown key 'hiden'"),
    ]
    for args, message in cases:
        monkeypatch.setattr(sys, "argv", ["adaptforce", *args])
        with pytest.raises(SystemExit) as info:
            main()
        err = capsys.readouterr().err
        assert info.value.code == 2, (args, err)
        assert message in err, (args, err)
        assert "Traceback" not in err and "training" not in err  # no progress bar before the error
    assert not (tmp_path / "m.json").exists()
