"""The fault campaign through the fake UR controller: the real ur_rtde clients, in real time.

``benchmarks/fault_campaign.py --backend ur`` starts the fake controller (its own process, on a
free loopback address), connects the UR backend, and injects the campaign's faults by wrapping
the backend; the loop paces to the controller's clock as on a real arm. One short campaign with
every kind of fault, and one with the machine loaded (a CPU hog per core) that checks that every
loop overrun, injected or not, ended in RETRACT or STOP.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from .conftest import UR_SCENARIO, require_ur_rtde

pytestmark = [pytest.mark.protocol, pytest.mark.slow, pytest.mark.timeout(240)]

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "fault_campaign.py"


def run_campaign(tmp_path: Path, *args: str) -> tuple[int, dict[str, Any], str]:
    require_ur_rtde()
    out = tmp_path / "campaign.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--backend", "ur", "--scenario", str(UR_SCENARIO),
                           "--quiet", "--out", str(out), *args], capture_output=True, text=True, timeout=200)
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    return proc.returncode, json.loads(out.read_text(encoding="utf-8")), proc.stdout


def test_fault_campaign_through_the_fake_ur(tmp_path):
    rc, s, out = run_campaign(tmp_path, "--duration-s", "24", "--seed", "5", "--settle-s", "0.3,0.8")
    print(out)
    assert s["config"]["backend"] == "ur"
    for kind, k in s["by_kind"].items():
        assert k["injected"] >= 1, (kind, k)
        assert k["handled_within_one_period"] == k["should_trigger"], (kind, k)
        assert k["by_the_named_check"] == k["should_trigger"], (kind, k)
    assert s["checks"]["rows_lost"] == 0 and s["rows_logged"] == s["rows_expected"] > 1500
    assert s["checks"]["true_force_over"] == 0 and 5.0 < s["true_force_max_N"] <= s["f_max_N"] + 1.0
    assert s["checks"]["breaches_not_acted_on"] == 0
    # A loaded machine makes real overruns: a benign fault may trigger here, nothing else may fail.
    assert set(s["failed_checks"]) <= {"benign_triggered"}, s["checks"]
    assert rc == (0 if s["passed"] else 1)


def _cpu_hogs(n: int) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_overruns_are_handled_on_a_loaded_machine(tmp_path):
    # A busy loop per core competes with the fake controller and the client for the CPU; the
    # campaign injects overruns on top. Whatever the jitter, every period longer than the limit
    # must have been acted on (RETRACT or STOP): never ignored. No timing threshold is asserted.
    hogs = _cpu_hogs(max(2, os.cpu_count() or 2))
    try:
        _, s, out = run_campaign(tmp_path, "--duration-s", "14", "--seed", "2", "--kinds", "overrun",
                                 "--settle-s", "0.3,0.8")
    finally:
        for h in hogs:
            h.kill()
        for h in hogs:
            h.wait(timeout=10)
    pw, pr = s["period_wall_s"], s["period_robot_s"]
    print(f"\nperiod jitter under load (wall clock): mean {pw['mean_s'] * 1e3:.2f} ms, std {pw['std_s'] * 1e3:.2f} ms, "
          f"p99 {pw['p99_s'] * 1e3:.2f} ms, max {pw['max_s'] * 1e3:.1f} ms over {pw['n']} periods; "
          f"robot clock: std {pr['std_s'] * 1e3:.2f} ms, max {pr['max_s'] * 1e3:.1f} ms")
    print(f"overruns in the logs: {s['limit_breaching_rows']['overrun']} "
          f"({s['by_kind']['overrun']['should_trigger']} injected); spontaneous safety actions: "
          f"{s['spontaneous_safety_actions']}")
    k = s["by_kind"]["overrun"]
    assert k["should_trigger"] >= 1, out
    assert k["handled_within_one_period"] == k["should_trigger"], out
    assert s["limit_breaching_rows"]["overrun"] >= k["should_trigger"]
    assert s["breaches_not_acted_on"]["overrun"] == 0, out  # injected or caused by the load
    assert s["checks"]["breaches_not_acted_on"] == 0, out
    assert s["checks"]["rows_lost"] == 0
