"""Fault campaign: random faults against the real control loop and safety layer, in one long session.

The hybrid controller regulates a reference force (a cycle of 5-20 N steps) on the built-in
simulator's tissue, or through the fake UR controller with ``--backend ur``, for ten simulated
minutes at 100 Hz by default. Every few seconds of steady REGULATE a random fault is injected
(explicit ``--seed``, recorded) by wrapping the robot (:mod:`adaptforce.robots.faults`); the loop
(:func:`adaptforce.loop.run_episode`) and the safety layer are the library's own, unchanged.

Faults, and which must trigger a safety action (RETRACT, or STOP for a lost connection)
---------------------------------------------------------------------------------------
``nan``         a NaN force, position or time for 1-3 readings: always.
``stale``       the same reading (same ``time_s``) repeated: when held longer than
                ``[safety] stale_after_s``; a short hold (benign) must not.
``spike``       a force reading of f_max + 0.5 ... 20 N for 1-3 readings: always; a spike to just
                below f_max (benign) must not.
``disconnect``  a RobotError from ``read``, ``command_velocity`` or ``wait``: always (STOP).
``overrun``     one period late by more than ``[safety] max_overrun_s``: always; late by at most
                half of it (benign) must not.
``clock``       a reading earlier than the previous one (``glitch``: one reading; ``step``: the
                clock stays shifted back): always.

After each fault that ends in RETRACT the controller retracts and approaches again by itself;
after one that ends in STOP (a lost connection, or ``max_retracts`` retracts) the campaign starts
a new episode (a new approach, as an operator would after reconnecting).

What is checked (each count must be zero; the exit status is 1 otherwise, 2 on a usage error)
-----------------------------------------------------------------------------------------------
* every fault that should trigger ended in RETRACT or STOP within one control period of the
  period it became detectable (a stale reading only after ``stale_after_s``), and by the check
  named for it (``non-finite``, ``backwards``, ``no new reading``, ``loop period``, ``above
  f_max``, ``robot error``); no benign fault triggered one (simulator only: on a real-time
  backend a busy machine adds its own overruns);
* every period's log row is present (rows logged = periods run, + the STOP row the loop adds
  after a robot error);
* no sampled true force above f_max + 1 N (the simulator's ground truth, every simulated
  period; the fake UR reports its maximum);
* every logged reading that breaches a limit (non-finite, force above f_max, time backwards,
  stale beyond the limit, a period longer than the limit) is in RETRACT or STOP;
* no fault retract cut short (a "retract did not complete in time" STOP sooner than the retract
  timeout) and none running past its timeout without a STOP;
* every requested kind of fault was injected at least once (a campaign that tested nothing fails).

Usage::

    python benchmarks/fault_campaign.py                          # 600 s simulated, seed 0
    python benchmarks/fault_campaign.py --duration-s 60 --seed 3 --out campaign.json
    python benchmarks/fault_campaign.py --backend ur --duration-s 120   # through the fake UR (real time)
    python benchmarks/fault_campaign.py --kinds clock,nan --disconnect-at read,wait
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adaptforce.artifacts import check_output_file, write_json
from adaptforce.config import ScenarioConfig, load_scenario
from adaptforce.control.controller import ControllerConfig, HybridController, StiffnessScheduledGain
from adaptforce.control.modes import Mode, Transition
from adaptforce.errors import InputError, RobotError
from adaptforce.loop import EpisodeLog, ReferenceProfile, run_episode
from adaptforce.robots.faults import INJECTABLE, VARIANTS, FaultSpec, FaultyRobot, wrap
from adaptforce.robots.protocol import Robot
from adaptforce.robots.sim import SimulatedArm

SCHEMA_VERSION = 1
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: The substring of the transition reason that names the check each fault must trip.
REASON_OF: dict[str, tuple[str, ...]] = {
    "nan": ("non-finite",),
    "stale": ("no new reading",),
    "spike": ("above f_max", "above gate"),
    "disconnect": ("robot error",),
    "overrun": ("loop period",),
    "clock": ("backwards",),
}
#: Which faults must trigger a safety action (the benign variants of the others must not).
SHOULD_TRIGGER = {
    "nan": "always",
    "stale": "held longer than stale_after_s",
    "spike": "above f_max",
    "disconnect": "always (STOP)",
    "overrun": "late by more than max_overrun_s",
    "clock": "always",
}
ACTION_MODES = (Mode.RETRACT.value, Mode.STOP.value)


# --------------------------------------------------------------------------------------
# Configuration and records
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignConfig:
    """What to run (SI units).

    Attributes
    ----------
    backend : str
        ``"sim"`` (the built-in simulator) or ``"ur"`` (the fake UR controller, real time).
    duration_s : float
        Campaign length in the robot's time [s].
    seed : int
        Seeds the faults, their times and parameters, and the simulator.
    scenario : Path or None
        Scenario file (default: the built-in one; ``examples/ur_scenario.toml`` for ``ur``).
    zone : str or None
        Zone under the probe (default: the scenario's first).
    kinds : tuple of str
        Faults to inject (of :data:`adaptforce.robots.faults.INJECTABLE`).
    disconnect_at : tuple of str
        Calls in which a lost connection may happen (``read``, ``command``, ``wait``).
    references_N : tuple of float
        The reference cycle [N], each held ``reference_hold_s``.
    reference_hold_s : float
    settle_s : tuple of float
        Steady REGULATE before a fault, drawn uniformly in this range [s].
    benign_share : float
        Share of ``stale``, ``spike`` and ``overrun`` faults drawn below their limit.
    """

    backend: str = "sim"
    duration_s: float = 600.0
    seed: int = 0
    scenario: Path | None = None
    zone: str | None = None
    kinds: tuple[str, ...] = INJECTABLE
    disconnect_at: tuple[str, ...] = VARIANTS["disconnect"]
    references_N: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 15.0, 10.0)
    reference_hold_s: float = 4.0
    settle_s: tuple[float, float] = (0.5, 2.0)
    benign_share: float = 0.25


@dataclass
class Injection:
    """One injected fault: what was injected, where, and what the controller did."""

    number: int
    kind: str
    variant: str
    periods: int
    value: float
    should_trigger: bool
    expect: str  # "retract", "stop" or "none"
    episode: int
    first_row: int  # episode row of the first affected reading
    due_row: int  # row in which it became detectable (benign: the last row it affected)
    campaign_time_s: float
    action_row: int | None = None
    action: str = ""
    reason: str = ""
    reaction_periods: int | None = None
    reaction_s: float | None = None
    since_injection_periods: int | None = None
    since_injection_s: float | None = None
    handled: bool = False
    right_check: bool = False
    triggered: bool = False
    retract_end: str = ""
    retract_s: float | None = None
    cut_short: bool = False
    past_timeout: bool = False


@dataclass
class EpisodeRecord:
    """One run_episode call of the campaign."""

    number: int
    start_read: int
    reads: int
    rows: int
    rows_expected: int
    end_reason: str
    robot_error: str | None
    duration_s: float
    breaches: dict[str, int] = field(default_factory=dict)
    limit_rows: dict[str, int] = field(default_factory=dict)
    spontaneous: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------
# The campaign
# --------------------------------------------------------------------------------------


def make_controller(scenario: ScenarioConfig) -> HybridController:
    """The library's hybrid controller with the analytic stiffness-scheduled gain (no trained module)."""
    return HybridController(StiffnessScheduledGain(0.15), ControllerConfig.for_scenario(scenario), scenario.safety)


class Campaign:
    """Schedules faults on a :class:`FaultyRobot`, runs episodes and checks what happened.

    Parameters
    ----------
    robot : FaultyRobot
        The wrapped backend (tared, out of contact).
    scenario : ScenarioConfig
    config : CampaignConfig
    reconnect : callable, optional
        Returns a fresh backend after a robot error that was not injected (None: reuse).
    progress : callable, optional
        Called with a line of progress every few seconds of wall time.
    """

    def __init__(self, robot: FaultyRobot, scenario: ScenarioConfig, config: CampaignConfig, *,
                 reconnect: Callable[[], Robot] | None = None, progress: Callable[[str], None] | None = None,
                 progress_interval_s: float = 3.0) -> None:
        self.robot, self.scenario, self.cfg = robot, scenario, config
        self.reconnect_fn, self.progress, self.progress_interval_s = reconnect, progress, progress_interval_s
        self.rng = np.random.default_rng([config.seed, 0xFA17])
        self.controller = make_controller(scenario)
        self.T = float(robot.period_s)
        self.safety = scenario.safety
        self.retract_timeout_s = self.controller.modes.config.retract_timeout_s
        self.injections: list[Injection] = []
        self.episodes: list[EpisodeRecord] = []
        self._kind_queue: list[str] = []
        self._elapsed_s = 0.0  # campaign time before the current episode
        self._wall0 = time.monotonic()
        self._last_progress = self._wall0
        robot.before_read = self._before_read

    # -- scheduling ------------------------------------------------------------------------------

    def _campaign_time(self) -> float:
        tt = self.robot.true_time_s
        if len(tt) <= self._ep_start:
            return self._elapsed_s
        return self._elapsed_s + (tt[-1] - tt[self._ep_start])

    def _next_kind(self) -> str:
        # Shuffled rounds: every kind once per round, in a random order.
        if not self._kind_queue:
            self._kind_queue = list(self.rng.permutation(list(self.cfg.kinds)))
        return str(self._kind_queue.pop())

    def _draw_delay(self) -> int:
        lo, hi = self.cfg.settle_s
        return round(float(self.rng.uniform(lo, hi)) / self.T)

    def _on_transition(self, tr: Transition) -> None:
        row = self.robot.reads - 1 - self._ep_start
        self._transitions.append((row, tr))
        self._mode = tr.to_mode
        if tr.to_mode is Mode.REGULATE:
            self._regulating_from = self.robot.reads
            self._delay = self._draw_delay()

    def _before_read(self, i: int) -> None:
        now = time.monotonic()
        if self.progress is not None and now - self._last_progress >= self.progress_interval_s:
            self._last_progress = now
            self.progress(f"fault campaign: {self._campaign_time():7.1f} / {self.cfg.duration_s:g} s, "
                          f"{len(self.injections)} faults injected, {now - self._wall0:.0f} s elapsed")
        if (self._mode is not Mode.REGULATE or self._regulating_from is None or not self.robot.connected
                or self.robot.busy or i < self._blocked_until or i - self._regulating_from < self._delay):
            return
        tau = self._campaign_time()
        phase = tau % self.cfg.reference_hold_s
        if phase < 1.0 or self.cfg.reference_hold_s - phase < 0.5 or tau > self.cfg.duration_s - 2.0:
            return  # only in steady regulation, and with time left to see the outcome
        self._inject(i, tau)

    def _inject(self, i: int, tau: float) -> None:
        rng, T, sc = self.rng, self.T, self.safety
        kind = self._next_kind()
        row = i - self._ep_start
        benign = kind in ("stale", "spike", "overrun") and rng.random() < self.cfg.benign_share
        simulated = self.cfg.backend == "sim"
        variant, periods, value = "", 1, math.nan
        first = due = row
        if kind == "nan":
            variant = str(rng.choice(VARIANTS["nan"], p=[0.6, 0.2, 0.2]))
            periods = int(rng.integers(1, 4))
        elif kind == "stale":
            j_due = stale_repeats(sc.stale_after_s, T)
            benign_max = math.floor(min(sc.stale_after_s, sc.max_overrun_s) / (2.0 * T) + 1e-9)
            benign = benign and benign_max >= 1
            periods = int(rng.integers(1, benign_max + 1)) if benign else int(rng.integers(j_due, j_due + 21))
            first = row + 1
            due = row + periods + 1 if benign else row + j_due  # benign: up to the fresh reading after it
        elif kind == "spike":
            if benign:
                value = float(rng.uniform(sc.f_max_N - 5.0, sc.f_max_N - 1.0))
            else:
                value = sc.f_max_N + float(rng.uniform(0.5, 20.0))
                periods = int(rng.integers(1, 4))
        elif kind == "disconnect":
            variant = str(rng.choice(list(self.cfg.disconnect_at)))
            if variant == "wait":
                first = due = row + 1
        elif kind == "overrun":
            half = sc.max_overrun_s / 2.0
            if benign and simulated:
                n_max = math.floor(half / T + 1e-9)
                benign = n_max >= 1
                value = T * int(rng.integers(1, n_max + 1)) if benign else 0.0
            elif benign:
                value = float(rng.uniform(min(T, half), half))
            if not benign:
                value = float(rng.uniform(sc.max_overrun_s + 2.0 * T, sc.max_overrun_s + 0.2))
                if simulated:
                    value = T * round(value / T)
            first = due = row + 1
        else:  # clock
            variant = str(rng.choice(VARIANTS["clock"], p=[0.6, 0.4]))
            value = float(np.exp(rng.uniform(math.log(1e-3), math.log(2.0))))
        spec = FaultSpec(kind, variant, periods, value)
        should = not benign
        self.robot.inject(spec)
        self._blocked_until = self._ep_start + due + 2  # one fault at a time: until its outcome is seen
        self.injections.append(Injection(
            number=len(self.injections), kind=kind, variant=spec.resolved_variant if variant else "",
            periods=periods, value=value, should_trigger=should,
            expect="none" if not should else ("stop" if kind == "disconnect" else "retract"),
            episode=len(self.episodes), first_row=first, due_row=due, campaign_time_s=tau))
        if not should:
            # Benign: regulate on, and wait a settle time after it before the next fault.
            self._regulating_from = self._ep_start + due + 1
            self._delay = self._draw_delay()

    # -- running ---------------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Run the whole campaign; return the summary (see :func:`summarize`)."""
        with tempfile.TemporaryDirectory(prefix="fault_campaign_") as tmp:
            stuck = 0
            while self._elapsed_s < self.cfg.duration_s - 1e-9 * self.T:
                before = self._elapsed_s
                self._run_episode(Path(tmp) / f"episode_{len(self.episodes)}.csv")
                stuck = stuck + 1 if self._elapsed_s - before < 10 * self.T else 0
                if stuck >= 5:
                    raise RuntimeError("the campaign is stuck: five episodes in a row ended at once "
                                       f"({self.episodes[-1].end_reason})")
        return summarize(self)

    def profile_from(self, tau: float, remaining_s: float) -> ReferenceProfile:
        """The reference cycle from campaign time ``tau`` on, as a profile on episode time."""
        h, refs = self.cfg.reference_hold_s, self.cfg.references_N
        k = math.floor(tau / h + 1e-9)
        steps = [(0.0, refs[k % len(refs)])]
        while (k + 1) * h < tau + remaining_s:
            k += 1
            steps.append((k * h - tau, refs[k % len(refs)]))
        return ReferenceProfile.steps(steps)

    def _run_episode(self, log_path: Path) -> None:
        robot = self.robot
        robot.clear()
        self._ep_start = robot.reads
        self._transitions: list[tuple[int, Transition]] = []
        self._mode: Mode = Mode.APPROACH
        self._regulating_from: int | None = None
        self._blocked_until = 0
        self._stops_before = robot.stops_after_loss
        self._delay = self._draw_delay()
        remaining = self.cfg.duration_s - self._elapsed_s
        error: str | None = None
        injected_loss = False
        try:
            log = run_episode(robot, self.controller, self.profile_from(self._elapsed_s, remaining), remaining,
                              log_path=log_path, on_transition=self._on_transition,
                              metadata={"campaign_seed": self.cfg.seed, "episode": len(self.episodes)})
        except RobotError as exc:
            error = str(exc)
            injected_loss = not robot.connected
            log = EpisodeLog.load_csv(log_path)
        reads = robot.reads - self._ep_start
        tt = robot.true_time_s
        duration = (tt[-1] - tt[self._ep_start]) + self.T if reads else 0.0
        rec = EpisodeRecord(number=len(self.episodes), start_read=self._ep_start, reads=reads, rows=len(log),
                            rows_expected=reads + (1 if error is not None else 0), end_reason=log.end_reason,
                            robot_error=error, duration_s=duration)
        if error is not None and self._transitions is not None:
            # The STOP row the loop adds after a robot error is the log's last row.
            self._transitions = [(r, tr) if not tr.reason.startswith("robot error") else (len(log) - 1, tr)
                                 for r, tr in self._transitions]
        self._analyse(rec, log, injected_loss)
        self.episodes.append(rec)
        self._elapsed_s += duration
        if error is not None:
            fresh = None if injected_loss or self.reconnect_fn is None else self.reconnect_fn()
            robot.reconnect(fresh)

    # -- checking ----------------------------------------------------------------------------------

    def _true_times(self, rec: EpisodeRecord) -> np.ndarray:
        """The robot's own time of every row [s] (rows after the last read: one period each)."""
        tt = np.asarray(self.robot.true_time_s[self._ep_start:self._ep_start + rec.reads], dtype=float)
        extra = max(0, rec.rows - tt.size)
        last = tt[-1] if tt.size else 0.0
        return np.concatenate([tt, last + self.T * np.arange(1, extra + 1)])

    def _analyse(self, rec: EpisodeRecord, log: EpisodeLog, injected_loss: bool) -> None:
        T, sc = self.T, self.safety
        true_t = self._true_times(rec)
        acts = [(r, tr) for r, tr in self._transitions if tr.to_mode in (Mode.RETRACT, Mode.STOP)]
        mine = [inj for inj in self.injections if inj.episode == rec.number]
        attributed: set[int] = set()
        for inj in mine:
            lo, hi = inj.first_row, inj.due_row + 1
            if inj.kind == "disconnect":
                lo = min(lo, inj.due_row)
            window = [(r, tr) for r, tr in acts if lo <= r <= hi]
            attributed.update(id(tr) for _, tr in window)
            if not inj.should_trigger:
                inj.triggered = bool(window)  # a benign fault must cause no safety action at all
                continue
            later = [(r, tr) for r, tr in acts if r >= lo]
            if not later:
                continue
            r, tr = later[0]
            inj.action_row, inj.action, inj.reason = r, tr.to_mode.value, tr.reason
            inj.reaction_periods = r - inj.due_row
            t_at = float(true_t[r]) if r < true_t.size else math.nan
            inj.reaction_s = t_at - float(true_t[min(inj.due_row, true_t.size - 1)])
            start = (float(true_t[inj.first_row - 1]) + T) if inj.kind == "overrun" else float(true_t[inj.first_row])
            inj.since_injection_s = t_at - start
            inj.since_injection_periods = round(inj.since_injection_s / T) if math.isfinite(t_at) else None
            inj.right_check = any(s in tr.reason for s in REASON_OF[inj.kind])
            inj.handled = r <= inj.due_row + 1 and inj.action in ACTION_MODES
            if inj.kind == "disconnect":
                # ... and the loop told the robot to stop (it cannot reach it: the call is a no-op).
                inj.handled = inj.handled and inj.action == Mode.STOP.value and injected_loss \
                    and self.robot.stops_after_loss > self._stops_before
            if tr.to_mode is Mode.RETRACT:
                self._retract_outcome(inj, r, true_t)
        # Safety actions no injected fault explains (a finding, not a failure by itself).
        for _, tr in acts:
            if id(tr) not in attributed and tr.from_mode in (Mode.REGULATE, Mode.APPROACH):
                rec.spontaneous.append(f"{tr.to_mode.value}: {tr.reason}")
        rec.limit_rows, rec.breaches = breaches_not_acted_on(log, T, sc.f_max_N, sc.stale_after_s, sc.max_overrun_s)

    def _retract_outcome(self, inj: Injection, row: int, true_t: np.ndarray) -> None:
        end = next(((r, tr) for r, tr in self._transitions if r >= row and tr.from_mode is Mode.RETRACT), None)
        t0 = float(true_t[row])
        if end is None:
            # Still retracting when the episode ended.
            inj.retract_end = "episode ended"
            inj.retract_s = float(true_t[-1]) - t0
        else:
            r, tr = end
            inj.retract_end = f"{tr.to_mode.value}: {tr.reason}"
            inj.retract_s = float(true_t[min(r, true_t.size - 1)]) - t0
            inj.cut_short = (tr.to_mode is Mode.STOP and "did not complete in time" in tr.reason
                             and inj.retract_s < self.retract_timeout_s - 1.5 * self.T)
        # However it ended, a retract may not last longer than its timeout (plus a period of slack).
        inj.past_timeout = inj.retract_s > self.retract_timeout_s + 2.0 * self.T


def stale_repeats(stale_after_s: float, period_s: float) -> int:
    """Repeats of one reading after which it is stale: the first count whose age exceeds the limit.

    The age is counted in nominal periods, summed as the safety monitor sums them (so that a
    limit of a whole number of periods falls where the monitor's floating-point sum puts it).
    """
    age, n = 0.0, 0
    while not age > stale_after_s:
        age += period_s
        n += 1
    return n


def breaches_not_acted_on(log: EpisodeLog, period_s: float, f_max_N: float, stale_after_s: float,
                          max_overrun_s: float) -> tuple[dict[str, int], dict[str, int]]:
    """Rows of a log whose reading breaches a limit: all of them, and those neither in RETRACT nor STOP.

    The rows are read as the loop saw them: the measured period of a row is its time minus the
    last finite time before it. Borderline cases (a period within 1 µs of the limit, a reading
    repeated for less than half a period beyond ``stale_after_s``) are not counted.

    Returns
    -------
    seen, not_acted_on : dict
        Row counts per limit (``nonfinite``, ``force``, ``clock``, ``stale``, ``overrun``).
    """
    t, f, x, mode = log.time_s, log.force_N, log.position_m, log.mode
    seen = {"nonfinite": 0, "force": 0, "clock": 0, "stale": 0, "overrun": 0}
    counts = dict(seen)
    last: float | None = None
    latest = -math.inf
    repeats = 0
    stale_repeats = stale_after_s / period_s + 0.5
    for i in range(len(log)):
        acted = mode[i] in ACTION_MODES
        ti = float(t[i])
        bad: list[str] = []
        if not (math.isfinite(ti) and math.isfinite(float(f[i])) and math.isfinite(float(x[i]))):
            bad.append("nonfinite")
        else:
            if ti < latest:
                bad.append("clock")
            if last is not None and ti == last:
                repeats += 1
                if repeats > stale_repeats:
                    bad.append("stale")
            else:
                repeats = 0
            if last is not None and ti - last > period_s + max_overrun_s + 1e-6 and ti >= latest:
                bad.append("overrun")
            if float(f[i]) > f_max_N:
                bad.append("force")
        if math.isfinite(ti):
            last = ti
            latest = max(latest, ti)
        for b in bad:
            seen[b] += 1
            if not acted:
                counts[b] += 1
    return seen, counts


# --------------------------------------------------------------------------------------
# Summary and report
# --------------------------------------------------------------------------------------


def _period_stats(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    return {"n": int(values.size), "mean_s": float(values.mean()), "std_s": float(values.std()),
            "p50_s": float(np.percentile(values, 50)), "p99_s": float(np.percentile(values, 99)),
            "max_s": float(values.max())}


def summarize(c: Campaign, *, true_force_max_N: float | None = None) -> dict[str, Any]:
    """The campaign's figures as a JSON-ready dict (``checks``: the must-be-zero counts)."""
    injections, episodes, sc = c.injections, c.episodes, c.safety
    by_kind: dict[str, dict[str, Any]] = {}
    for kind in c.cfg.kinds:
        mine = [i for i in injections if i.kind == kind]
        should = [i for i in mine if i.should_trigger]
        benign = [i for i in mine if not i.should_trigger]
        by_kind[kind] = {
            "injected": len(mine), "should_trigger": len(should),
            "handled_within_one_period": sum(i.handled for i in should),
            "by_the_named_check": sum(i.handled and i.right_check for i in should),
            "benign": len(benign), "benign_triggered": sum(i.triggered for i in benign),
            "variants": dict(Counter(i.variant for i in mine if i.variant)),
            "ended_in_stop": sum(i.action == Mode.STOP.value for i in should),
        }
    should_all = [i for i in injections if i.should_trigger]
    periods_run = sum(e.reads for e in episodes)
    rows_lost = sum(max(0, e.rows_expected - e.rows) for e in episodes)
    limit = sc.f_max_N + 1.0
    robot = c.robot
    if true_force_max_N is None:
        tf_max = robot.true_force_max_N if robot.true_force_samples else math.nan
        tf_over = robot.true_force_over
        tf_samples = robot.true_force_samples
    else:
        tf_max, tf_samples = true_force_max_N, None
        tf_over = int(true_force_max_N > limit)
    breaches = Counter()
    for e in episodes:
        breaches.update(e.breaches)
    handled = [i for i in should_all if i.handled]
    worst = max(handled, key=lambda i: (i.reaction_periods or 0, i.reaction_s or 0.0), default=None)
    worst_inj = max(handled, key=lambda i: (i.since_injection_s or 0.0), default=None)
    kinds_missing = [k for k in c.cfg.kinds if by_kind[k]["injected"] == 0]
    checks = {
        "unhandled": sum(not i.handled for i in should_all),
        "wrong_check": sum(i.handled and not i.right_check for i in should_all),
        "benign_triggered": sum(i.triggered for i in injections if not i.should_trigger),
        "rows_lost": rows_lost,
        "true_force_over": tf_over,
        "breaches_not_acted_on": sum(breaches.values()),
        "retracts_cut_short": sum(i.cut_short for i in injections),
        "retracts_past_timeout": sum(i.past_timeout for i in injections),
        "kinds_not_injected": len(kinds_missing),
    }
    failing = [k for k, v in checks.items() if v and not (k == "benign_triggered" and c.cfg.backend != "sim")]
    # Period jitter: the intervals between consecutive reads of one episode, without those an
    # injected overrun made long.
    keep = np.ones(max(0, len(robot.wall_s) - 1), dtype=bool)
    for e in episodes:
        if e.start_read > 0:
            keep[e.start_read - 1] = False  # across two episodes
    for i in injections:
        if i.kind == "overrun":
            j = episodes[i.episode].start_read + i.first_row - 1
            if 0 <= j < keep.size:
                keep[j] = False
    wall = np.diff(np.asarray(robot.wall_s))[keep]
    dt_robot = np.diff(np.asarray(robot.true_time_s))[keep]
    dt_robot = dt_robot[np.isfinite(dt_robot) & (dt_robot > 0)]
    limit_rows = Counter()
    for e in episodes:
        limit_rows.update(e.limit_rows)
    cfg = asdict(c.cfg)
    cfg["scenario"] = str(c.cfg.scenario) if c.cfg.scenario is not None else None
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": "fault campaign",
        "config": cfg,
        "period_s": c.T,
        "f_max_N": sc.f_max_N,
        "safety": asdict(sc),
        "retract_timeout_s": c.retract_timeout_s,
        "campaign_time_s": sum(e.duration_s for e in episodes),
        "wall_time_s": time.monotonic() - c._wall0,
        "episodes": len(episodes),
        "episode_end_reasons": dict(Counter(e.end_reason.split(":")[0] for e in episodes)),
        "periods_run": periods_run,
        "rows_logged": sum(e.rows for e in episodes),
        "rows_expected": sum(e.rows_expected for e in episodes),
        "faults_injected": len(injections),
        "should_trigger": len(should_all),
        "handled_within_one_period": len(handled),
        "by_kind": by_kind,
        "kinds_not_injected": kinds_missing,
        "true_force_limit_N": limit,
        "true_force_max_N": tf_max,
        "true_force_samples": tf_samples,
        "limit_breaching_rows": dict(limit_rows),
        "breaches_not_acted_on": dict(breaches),
        "longest_reaction": None if worst is None else {
            "periods": worst.reaction_periods, "s": worst.reaction_s, "kind": worst.kind, "number": worst.number},
        "longest_since_injection": None if worst_inj is None else {
            "periods": worst_inj.since_injection_periods, "s": worst_inj.since_injection_s, "kind": worst_inj.kind,
            "number": worst_inj.number},
        "spontaneous_safety_actions": [s for e in episodes for s in e.spontaneous],
        "period_wall_s": _period_stats(wall[wall > 0]) if wall.size else {},
        "period_robot_s": _period_stats(dt_robot),
        "checks": checks,
        "failed_checks": failing,
        "passed": not failing,
        "injections": [asdict(i) for i in injections],
    }


def report(s: dict[str, Any]) -> str:
    """The printed figures."""
    cfg = s["config"]
    T = s["period_s"]
    lines = [
        f"fault campaign: backend {cfg['backend']}, zone {cfg['zone']}, seed {cfg['seed']}, "
        f"{s['campaign_time_s']:.1f} s of robot time at {1.0 / T:g} Hz in {s['wall_time_s']:.1f} s, "
        f"{s['episodes']} episodes ({', '.join(f'{k} {v}' for k, v in s['episode_end_reasons'].items())})",
        "",
        f"{'fault':11s} {'injected':>8s} {'should':>7s} {'handled':>8s} {'by check':>9s} {'STOP':>5s} "
        f"{'benign':>7s} {'b.trig':>7s}  must trigger when",
    ]
    for kind, k in s["by_kind"].items():
        lines.append(f"{kind:11s} {k['injected']:8d} {k['should_trigger']:7d} {k['handled_within_one_period']:8d} "
                     f"{k['by_the_named_check']:9d} {k['ended_in_stop']:5d} {k['benign']:7d} "
                     f"{k['benign_triggered']:7d}  {SHOULD_TRIGGER[kind]}")
    ch = s["checks"]
    counts = ", ".join(f"{kind} {k['injected']}" for kind, k in s["by_kind"].items())
    lines += [
        "",
        f"faults injected: {s['faults_injected']} "
        f"({counts})",
        f"ended in RETRACT or STOP within one control period: {s['handled_within_one_period']} "
        f"of {s['should_trigger']} that should (benign ones that triggered: {ch['benign_triggered']})",
        f"log rows lost: {ch['rows_lost']} (rows logged {s['rows_logged']}, expected {s['rows_expected']}: "
        f"{s['periods_run']} periods run + one STOP row per robot error)",
    ]
    if s["true_force_samples"] is not None:
        lines.append(f"true-force samples above f_max + 1 N ({s['true_force_limit_N']:g} N): {ch['true_force_over']} "
                     f"of {s['true_force_samples']} (max {s['true_force_max_N']:.2f} N)")
    else:
        lines.append(f"true force above f_max + 1 N ({s['true_force_limit_N']:g} N): "
                     f"{'yes' if ch['true_force_over'] else 'no'} (max {s['true_force_max_N']:.2f} N, "
                     "the fake UR's own maximum)")
    lr, li = s["longest_reaction"], s["longest_since_injection"]
    if lr is not None:
        lines.append(f"longest reaction: {lr['periods']} periods ({lr['s']:.3f} s) after the fault became "
                     f"detectable ({lr['kind']} #{lr['number']}); from injection: {li['periods']} periods "
                     f"({li['s']:.3f} s, {li['kind']} #{li['number']})")
    lines += [
        f"logged readings beyond a limit: {sum(s['limit_breaching_rows'].values())} "
        f"({', '.join(f'{k} {v}' for k, v in s['limit_breaching_rows'].items() if v) or 'none'}); "
        f"of them not in RETRACT or STOP: {ch['breaches_not_acted_on']}",
        f"fault retracts cut short (STOP before the retract timeout of {s['retract_timeout_s']:g} s): "
        f"{ch['retracts_cut_short']}; lasting longer than the timeout: {ch['retracts_past_timeout']}",
        f"handled, but by another check than the one named for the fault: {ch['wrong_check']}",
        f"spontaneous safety actions (no injected fault explains them): {len(s['spontaneous_safety_actions'])}"
        + (f" e.g. {s['spontaneous_safety_actions'][0]}" if s["spontaneous_safety_actions"] else ""),
    ]
    pw, pr = s["period_wall_s"], s["period_robot_s"]
    if cfg["backend"] != "sim" and pw:
        lines.append(f"period jitter (wall clock): mean {pw['mean_s'] * 1e3:.2f} ms, std {pw['std_s'] * 1e3:.2f} ms, "
                     f"p99 {pw['p99_s'] * 1e3:.2f} ms, max {pw['max_s'] * 1e3:.1f} ms; robot clock: "
                     f"std {pr.get('std_s', math.nan) * 1e3:.2f} ms, max {pr.get('max_s', math.nan) * 1e3:.1f} ms")
    if s["kinds_not_injected"]:
        lines.append(f"not injected (campaign too short?): {', '.join(s['kinds_not_injected'])}")
    lines.append("result: PASS" if s["passed"] else f"result: FAIL ({', '.join(s['failed_checks'])})")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def _list(text: str, allowed: tuple[str, ...], what: str) -> tuple[str, ...]:
    items = tuple(dict.fromkeys(s.strip() for s in text.split(",") if s.strip()))
    bad = [s for s in items if s not in allowed]
    if bad or not items:
        raise argparse.ArgumentTypeError(f"{what}: expected a comma-separated subset of {','.join(allowed)}, "
                                         f"got {text!r}")
    return items


def _floats(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected comma-separated finite numbers, got {text!r}")
    return vals


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python benchmarks/fault_campaign.py",
        description="Inject random faults (NaN, stale readings, force spikes, lost connection, loop overruns, "
        "time going backwards) into a long REGULATE session of the real control loop and safety layer, and "
        "check that every one was handled within one control period. Exit status 0: every check passed; "
        "1: one failed; 2: a usage error.",
    )
    p.add_argument("--backend", choices=("sim", "ur"), default="sim",
                   help="the built-in simulator (default), or the fake UR controller through ur_rtde (real time)")
    p.add_argument("--duration-s", type=float, default=600.0,
                   help="campaign length in robot time [s] (default: 600, ten minutes at 100 Hz)")
    p.add_argument("--seed", type=int, default=0, help="seeds the faults and the simulator (default: 0)")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario TOML (default: the built-in one; examples/ur_scenario.toml for --backend ur)")
    p.add_argument("--zone", default=None, help="zone under the probe (default: the scenario's first)")
    p.add_argument("--kinds", type=lambda s: _list(s, INJECTABLE, "--kinds"), default=INJECTABLE,
                   help=f"comma-separated faults to inject (default: all, {','.join(INJECTABLE)})")
    p.add_argument("--disconnect-at", type=lambda s: _list(s, VARIANTS["disconnect"], "--disconnect-at"),
                   default=VARIANTS["disconnect"],
                   help=f"calls in which the connection may be lost (default: {','.join(VARIANTS['disconnect'])})")
    p.add_argument("--references-N", type=_floats, default=CampaignConfig.references_N,
                   help="reference cycle [N] (default: "
                   f"{','.join(f'{r:g}' for r in CampaignConfig.references_N)})")
    p.add_argument("--reference-hold-s", type=float, default=CampaignConfig.reference_hold_s,
                   help="how long each reference of the cycle is held [s] (default: "
                   f"{CampaignConfig.reference_hold_s:g})")
    p.add_argument("--settle-s", type=_floats, default=CampaignConfig.settle_s,
                   help="MIN,MAX: steady REGULATE before each fault, drawn uniformly [s] (default: "
                   f"{','.join(f'{v:g}' for v in CampaignConfig.settle_s)})")
    p.add_argument("--out", type=Path, default=None, help="also write the summary as JSON to this file")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def _check_args(args: argparse.Namespace, scenario: ScenarioConfig) -> None:
    if not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise InputError(f"--duration-s must be > 0, got {args.duration_s!r}")
    if not all(0.0 < r < scenario.safety.f_max_N for r in args.references_N):
        raise InputError(f"--references-N must lie in (0, f_max = {scenario.safety.f_max_N:g}) N")
    if not (args.reference_hold_s >= 2.0):
        raise InputError(f"--reference-hold-s must be >= 2 s (faults go at least 1 s after a step), "
                         f"got {args.reference_hold_s!r}")
    if len(args.settle_s) != 2 or not 0.0 <= args.settle_s[0] <= args.settle_s[1]:
        raise InputError(f"--settle-s must be MIN,MAX with 0 <= MIN <= MAX, got {args.settle_s!r}")
    if args.zone is not None:
        scenario.zone(args.zone)


def _calibrate_sim(scenario: ScenarioConfig, zone: str, seed: int) -> float:
    """Wall seconds per simulated second of this machine (a short plain episode)."""
    arm = SimulatedArm.from_scenario(scenario, zone, seed=seed)
    arm.zero_force()
    t0 = time.perf_counter()
    run_episode(wrap(arm), make_controller(scenario), 10.0, 3.0)
    return (time.perf_counter() - t0) / 3.0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    say: Callable[[str], None] = (lambda line: None) if args.quiet else (
        lambda line: print(line, file=sys.stderr, flush=True))
    scenario_path = args.scenario
    if scenario_path is None and args.backend == "ur":
        scenario_path = EXAMPLES / "ur_scenario.toml"
    try:
        out = check_output_file(args.out, example="fault_campaign.json") if args.out is not None else None
        scenario = load_scenario(scenario_path)
        _check_args(args, scenario)
    except InputError as exc:
        print(f"fault_campaign: error: {exc}", file=sys.stderr)
        return 2
    zone = args.zone or scenario.zones[0].name
    cfg = CampaignConfig(backend=args.backend, duration_s=args.duration_s, seed=args.seed, scenario=scenario_path,
                         zone=zone, kinds=args.kinds, disconnect_at=args.disconnect_at,
                         references_N=args.references_N, reference_hold_s=args.reference_hold_s,
                         settle_s=(args.settle_s[0], args.settle_s[1]))
    limit = scenario.safety.f_max_N + 1.0
    if args.backend == "sim":
        per_s = _calibrate_sim(scenario, zone, args.seed)
        estimate = per_s * args.duration_s * 1.8 + 1.0
        print(f"estimated run time: {estimate:.0f} s ({args.duration_s:g} s simulated; one simulated second "
              f"takes {per_s * 1e3:.1f} ms here)", flush=True)
        arm = SimulatedArm.from_scenario(scenario, zone, seed=args.seed)
        arm.zero_force()
        campaign = Campaign(wrap(arm, true_force_limit_N=limit), scenario, cfg, progress=say)
        try:
            summary = campaign.run()
        except KeyboardInterrupt:
            print("fault_campaign: interrupted", file=sys.stderr)
            return 130
    else:
        print(f"estimated run time: {args.duration_s + 5.0:.0f} s (real time through the fake UR, plus its start)",
              flush=True)
        try:
            summary = _run_ur(scenario_path, scenario, cfg, say)
        except KeyboardInterrupt:
            print("fault_campaign: interrupted", file=sys.stderr)
            return 130
        except (RuntimeError, RobotError, InputError) as exc:
            print(f"fault_campaign: error: {exc}", file=sys.stderr)
            return 1
    print(report(summary), flush=True)
    if out is not None:
        write_json(out, summary)
        print(f"summary written to {out}")
    return 0 if summary["passed"] else 1


def _run_ur(scenario_path: Path, scenario: ScenarioConfig, cfg: CampaignConfig,
            say: Callable[[str], None]) -> dict[str, Any]:
    """The campaign through the fake UR controller (its own process, on a free loopback address)."""
    from adaptforce.robots.fake_ur.launch import start_fake_ur
    from adaptforce.robots.ur import connect_ur

    with tempfile.TemporaryDirectory(prefix="fault_campaign_ur_") as tmp:
        fake = start_fake_ur(scenario=scenario_path, zone=cfg.zone, summary_path=Path(tmp) / "fake.json")
        backends = []
        try:
            backends.append(connect_ur(scenario, host=fake.host))
            backends[-1].zero_force()

            def reconnect() -> Robot:
                backends[-1].close()
                backends.append(connect_ur(scenario, host=fake.host))
                return backends[-1]

            campaign = Campaign(wrap(backends[-1]), scenario, cfg, reconnect=reconnect, progress=say)
            campaign.run()
        finally:
            for b in backends:
                b.close()
            fake.stop()
        fake_summary = fake.summary()
        return summarize(campaign, true_force_max_N=float(fake_summary["max_true_force_N"]))


if __name__ == "__main__":
    sys.exit(main())
