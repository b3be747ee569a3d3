"""Indentation trials (paper §III-A) on any robot backend, their CSV files, and the tissue fit.

The protocol, per trial (:func:`indent_once`)
---------------------------------------------
1. Stand still for ``settle_s``, tare the force sensor *out of contact* (``zero_force``), and
   measure the sensor noise σ over ``noise_periods`` readings at rest.
2. Approach slowly (``approach_speed_m_s``) until the measured force exceeds the contact
   threshold, ``max(contact_threshold_N, contact_threshold_sigmas·σ)``, for
   ``contact_confirm_periods`` consecutive readings (one noisy spike is not a contact).
3. Press on at a steady speed (``press_speed_m_s``) until the measured force reaches
   ``force_limit_N``; then retract to the start pose and stop.
4. Locate the contact point: the force crosses the threshold well *below* the tissue surface
   (soft tissue has a long, soft toe: 0.3 N may need 2 mm), so depth 0 is instead the onset
   of the force rise, found by fitting ``f = (s0/k)·(exp(k·(p − p0)) − 1)`` for p > p0 (and 0
   above) to the readings below ``max(onset_fit_max_N, 4 × threshold)`` (:func:`locate_contact`).

A zone gets ``trials`` such presses (:func:`collect_indentation`); on the simulator each one
has its own tissue jitter, sensor-noise draw and surface phase, as repeated presses on a
person differ. Each zone's trials go to ``DIR/indentation/<zone>.csv`` (DESIGN.md §4.2)::

    # zone: forearm_volar
    # robot: SimulatedArm
    # press_speed_m_s: 0.005
    trial,depth_m,force_N
    0,0.0,0.0213
    ...

:func:`read_indentation_csv` reads such a file, also one from a real robot;
:func:`fit_indentation` averages each file's trials and fits the exponential model.

Safety: the press never goes deeper than ``max_depth_m`` below the threshold crossing, a
non-finite force reading aborts the trial, the approach and the press each end after twice
their nominal duration (a stale position reading cannot hide the travel), and any error
(also Ctrl-C) retracts the probe to the start pose before it propagates.
"""

from __future__ import annotations

from .._compat import moved_names
from ..config import IndentationConfig
from .collect import CollectResult, RobotFactory, ZoneCollection, collect_indentation, sim_factory
from .contact import ContactEstimate, locate_contact
from .csv_format import CSV_COLUMNS, IndentationData, TrialCurve, read_indentation_csv, write_indentation_csv
from .fit import AveragedCurve, average_indentation, fit_indentation, fit_zone_model, read_indentation_files
from .protocol import IndentationTrial, check_speeds, indent_once

__all__ = [
    "CSV_COLUMNS",
    "AveragedCurve",
    "CollectResult",
    "ContactEstimate",
    "FitOutput",
    "IndentationConfig",
    "IndentationData",
    "IndentationTrial",
    "RobotFactory",
    "TrialCurve",
    "ZoneCollection",
    "average_indentation",
    "check_speeds",
    "collect_indentation",
    "fit_and_save",
    "fit_indentation",
    "fit_zone_model",
    "indent_once",
    "locate_contact",
    "read_indentation_csv",
    "read_indentation_files",
    "sim_factory",
    "write_indentation_csv",
]

# The fit step that writes models.json and draws Fig. 6 lives in the pipeline layer now.
__getattr__ = moved_names(__name__, {"fit_and_save": "adaptforce.pipeline.fit",
                                     "FitOutput": "adaptforce.pipeline.fit"})
