"""The fault campaign (``benchmarks/fault_campaign.py``), short, on the simulator.

The campaign injects random faults into a REGULATE session of the library's own loop and safety
layer (wrapping the robot, :mod:`adaptforce.robots.faults`) and checks what they did. These tests
run it for 40 simulated seconds (about a second of wall time) and check its figures: every kind
of fault was really injected, every one that should trigger a safety action did so within one
control period and by the check named for it, no log row was lost, the true force never went
above f_max + 1 N. A broken safety layer makes the campaign fail (checked below), so the
campaign's passing figures mean something.

The tests at the end pin the bugs the campaign found, now fixed: a lost connection inside
``command_velocity`` lost that period's log row, and the retract timeout ran on the readings'
own time, so a timestamp that went back cut a retract short (a STOP in contact), a NaN one
disabled the timeout and frozen readings stopped it.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from adaptforce.config import load_scenario
from adaptforce.control.modes import Mode
from adaptforce.loop import run_episode
from adaptforce.robots.faults import INJECTABLE, FaultSpec, wrap
from adaptforce.robots.protocol import GroundTruth, Observation
from adaptforce.robots.sim import SimulatedArm

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "fault_campaign.py"
SHORT_S = "40"  # simulated seconds: about 14 faults, every kind at least twice (shuffled rounds)
# The connection is lost in read(), command_velocity() or wait(), at random.
MAIN_ARGS = ("--duration-s", SHORT_S, "--seed", "1")


def run_campaign(out_dir: Path, *args: str) -> tuple[int, dict[str, Any], str]:
    """Run the benchmark script; return its exit status, JSON summary and printed report."""
    out = out_dir / "campaign.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quiet", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    return proc.returncode, json.loads(out.read_text(encoding="utf-8")), proc.stdout


def load_benchmark() -> ModuleType:
    """The benchmark script as a module (it is not part of the package)."""
    spec = importlib.util.spec_from_file_location("fault_campaign_benchmark", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, dict[str, Any], str]:
    return run_campaign(tmp_path_factory.mktemp("campaign"), *MAIN_ARGS)


def test_every_kind_of_fault_was_injected_more_than_once(campaign):
    _, s, _ = campaign
    assert tuple(s["by_kind"]) == INJECTABLE
    for kind, k in s["by_kind"].items():
        assert k["injected"] >= 2, (kind, k)
        assert k["should_trigger"] >= 1, (kind, k)
    assert s["faults_injected"] == sum(k["injected"] for k in s["by_kind"].values())
    assert s["kinds_not_injected"] == []
    assert {i["variant"] for i in s["injections"] if i["kind"] == "disconnect"} <= {"read", "wait"}


def test_every_fault_that_should_trigger_ended_in_retract_or_stop_within_one_period(campaign):
    _, s, _ = campaign
    for kind, k in s["by_kind"].items():
        assert k["handled_within_one_period"] == k["should_trigger"], (kind, k)
        assert k["by_the_named_check"] == k["should_trigger"], (kind, k)
        assert k["benign_triggered"] == 0, (kind, k)
    assert s["handled_within_one_period"] == s["should_trigger"] > 10
    for inj in s["injections"]:
        if inj["should_trigger"]:
            assert inj["action"] == ("stop" if inj["kind"] == "disconnect" else "retract"), inj
            assert 0 <= inj["reaction_periods"] <= 1, inj
    assert 0 <= s["longest_reaction"]["periods"] <= 1
    assert s["longest_reaction"]["s"] <= s["period_s"] + 1e-9
    # A lost connection always STOPs; the other faults sometimes do (the max_retracts-th retract).
    assert s["by_kind"]["disconnect"]["ended_in_stop"] == s["by_kind"]["disconnect"]["should_trigger"]
    assert s["episode_end_reasons"].get("stop", 0) >= 1


def test_no_log_row_lost(campaign):
    _, s, _ = campaign
    assert s["checks"]["rows_lost"] == 0
    assert s["rows_logged"] == s["rows_expected"]
    robot_errors = s["by_kind"]["disconnect"]["injected"]
    assert s["rows_expected"] == s["periods_run"] + robot_errors
    # The periods really ran: 40 s at 100 Hz, less what the overruns skipped.
    assert 0.9 * float(SHORT_S) / s["period_s"] < s["periods_run"] <= float(SHORT_S) / s["period_s"] + 10


def test_true_force_never_above_f_max_plus_1N(campaign):
    _, s, _ = campaign
    assert s["checks"]["true_force_over"] == 0
    assert s["true_force_samples"] >= s["periods_run"]  # sampled every simulated period
    # It really pressed: the reference cycle goes up to 20 N.
    assert 15.0 < s["true_force_max_N"] <= s["f_max_N"] + 1.0


def test_every_logged_reading_beyond_a_limit_was_acted_on(campaign):
    _, s, _ = campaign
    assert s["checks"]["breaches_not_acted_on"] == 0
    rows = s["limit_breaching_rows"]
    for limit in ("nonfinite", "force", "clock", "stale", "overrun"):
        assert rows[limit] >= 1, rows


def test_exit_status_and_report(campaign):
    rc, s, out = campaign
    assert s["failed_checks"] == [], s["checks"]
    assert rc == 0 and s["passed"]
    for line in ("faults injected:", "ended in RETRACT or STOP within one control period:", "log rows lost: 0",
                 "true-force samples above f_max + 1 N (31 N): 0", "longest reaction:"):
        assert line in out, out
    assert out.rstrip().splitlines()[-2].startswith("result: ")


def test_the_campaign_fails_when_the_safety_layer_does_nothing():
    # The campaign measures the library: with the reading checks switched off it must report
    # faults that were not handled, and readings beyond a limit that nothing acted on.
    fc = load_benchmark()
    scenario = load_scenario()
    arm = SimulatedArm.from_scenario(scenario, "forearm_volar", seed=0)
    arm.zero_force()
    cfg = fc.CampaignConfig(duration_s=30.0, seed=4, zone="forearm_volar", disconnect_at=("read", "wait"))
    campaign = fc.Campaign(wrap(arm, true_force_limit_N=scenario.safety.f_max_N + 1.0), scenario, cfg)
    campaign.controller.safety.check_reading = lambda obs, dt_s, contact_position_m: None
    s = campaign.run()
    assert s["faults_injected"] >= 6
    assert s["checks"]["unhandled"] + s["checks"]["wrong_check"] > 0
    assert s["checks"]["breaches_not_acted_on"] > 0
    assert not s["passed"]


def test_out_is_checked_before_the_work(tmp_path):
    not_ours = tmp_path / "notes.json"
    not_ours.write_text('{"mine": true}\n', encoding="utf-8")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--duration-s", "600", "--out", str(not_ours)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""  # no estimate, no work
    assert proc.stderr.count("\n") == 1 and "notes.json" in proc.stderr
    assert not_ours.read_text(encoding="utf-8") == '{"mine": true}\n'


def test_help():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "--backend" in proc.stdout and "--seed" in proc.stdout and "--out" in proc.stdout


# --------------------------------------------------------------------------------------
# Bugs the campaign found (fixed: these keep them fixed)
# --------------------------------------------------------------------------------------


def test_losing_the_connection_in_command_velocity_loses_no_log_row(tmp_path):
    _, s, _ = run_campaign(tmp_path, "--duration-s", "20", "--kinds", "disconnect", "--disconnect-at", "command")
    assert s["by_kind"]["disconnect"]["injected"] >= 2
    assert s["by_kind"]["disconnect"]["handled_within_one_period"] == s["by_kind"]["disconnect"]["injected"]
    assert s["checks"]["rows_lost"] == 0, s["checks"]


def _regulating(*, arm: Any = None) -> tuple[Any, Any]:
    """A wrapped (tared) simulator and the campaign's controller."""
    scenario = load_scenario()
    inner = arm if arm is not None else SimulatedArm.from_scenario(scenario, "forearm_volar", seed=0)
    inner.zero_force()
    return wrap(inner), load_benchmark().make_controller(scenario)


def _inject_at(robot, read_index: int, spec: FaultSpec) -> None:
    def before(i: int) -> None:
        if i == read_index:
            robot.inject(spec)

    robot.before_read = before


def test_a_backwards_timestamp_does_not_cut_the_retract_short():
    robot, controller = _regulating()
    _inject_at(robot, 200, FaultSpec("clock", "glitch", value=1.6))  # 2 s in: regulating 10 N
    log = run_episode(robot, controller, 10.0, 6.0)
    (retract,) = [tr for tr in log.transitions if tr.to_mode is Mode.RETRACT]
    assert "backwards" in retract.reason  # caught at once ...
    after = [tr for tr in log.transitions if tr.from_mode is Mode.RETRACT]
    # ... and the retract goes up to its height (then APPROACH), as after any other fault.
    assert after and after[0].to_mode is Mode.APPROACH, [(tr.to_mode.value, tr.reason) for tr in log.transitions]


class _StuckArm(SimulatedArm):
    """A simulated arm that cannot move up (a probe caught on a fixture): a retract never completes."""

    def command_velocity(self, velocity_m_s: float) -> None:
        super().command_velocity(max(0.0, velocity_m_s) if self._stuck else velocity_m_s)

    _stuck = False


def _stuck_retract(spec: FaultSpec) -> tuple[list[tuple[str, str]], float, float]:
    scenario = load_scenario()
    arm = _StuckArm.from_scenario(scenario, "forearm_volar", seed=0)
    robot, controller = _regulating(arm=arm)
    _inject_at(robot, 200, spec)
    original = robot.before_read

    def before(i: int) -> None:
        original(i)
        arm._stuck = i >= 200

    robot.before_read = before
    log = run_episode(robot, controller, 10.0, 6.0)
    rows = [(tr.to_mode.value, tr.reason) for tr in log.transitions]
    retract_row = 200
    stop = [i for i, m in enumerate(log.mode) if m == Mode.STOP.value]
    true_t = robot.true_time_s
    stop_after_s = (true_t[stop[0]] - true_t[retract_row]) if stop else math.inf
    return rows, stop_after_s, controller.finish_timeout_s


def test_a_stuck_retract_stops_at_its_timeout():
    # The reference case of the two tests below: a NaN force (time intact) starts the retract,
    # the arm cannot move up, and the retract timeout STOPs it.
    rows, stop_after_s, timeout_s = _stuck_retract(FaultSpec("nan", "force"))
    assert stop_after_s <= timeout_s + 0.02, rows
    assert rows[-1] == ("stop", "retract did not complete in time")


def test_a_nan_timestamp_does_not_disable_the_retract_timeout():
    rows, stop_after_s, timeout_s = _stuck_retract(FaultSpec("nan", "time"))
    assert stop_after_s <= timeout_s + 0.02, rows


def test_frozen_readings_do_not_stop_the_retract_timeout():
    # Frozen for 3 s (> the 1.5 s retract timeout); the arm is stuck, so only the timeout can STOP.
    rows, stop_after_s, timeout_s = _stuck_retract(FaultSpec("stale", periods=300))
    assert stop_after_s <= timeout_s + 0.1, rows


def test_wrapper_passes_readings_through_untouched():
    scenario = load_scenario()
    a = SimulatedArm.from_scenario(scenario, "forearm_volar", seed=3)
    b = SimulatedArm.from_scenario(scenario, "forearm_volar", seed=3)
    w = wrap(b)
    assert isinstance(w.ground_truth(), GroundTruth)
    for v in (0.01, 0.02, -0.01):
        w.command_velocity(v)
        a.command_velocity(v)
        w.wait()
        a.wait()
        assert w.read() == a.read()
    assert isinstance(w.read(), Observation) and w.reads == 4
