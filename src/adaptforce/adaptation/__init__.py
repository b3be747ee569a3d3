"""The adaptation module (paper §II-D, §III-B): a small MLP from [r, f, df/dx] to the gain Kp.

Pipeline
--------
1. :func:`build_dataset` turns every value-iteration policy point (zone, reference r, depth x,
   Kp) into one training row: features ``[r, f(x), df/dx(x)]`` (N, N, N/m) from the zone's
   tissue model, label ``Kp`` [m/(N·s)]. Policies flagged unreachable or unconverged are skipped.
2. :func:`train_module` fits the network with JAX + optax (imported lazily, inside the call).
3. :class:`AdaptationModule` serves the network at run time with plain Python/NumPy: no JAX,
   microseconds per call, output clipped to the Kp range seen in training. It is stored as a
   schema-versioned ``module.json``. :meth:`AdaptationModule.predict_guarded` (the controller's
   gain) serves it safely outside its training data, on the :class:`TrainingSupport` stored
   with it: inputs clamped to the support at the same loop gain Kp·s, and never Kp = 0 away
   from the reference.
4. :func:`evaluate_fit` (per zone R², MAE, worst point) and :func:`leave_one_zone_out`
   (train on n − 1 zones, predict the held-out one: the paper's generalization claim, measured).
5. :func:`adaptforce.pipeline.train.train_from_file` is what ``adaptforce train`` runs: all of
   the above, plus ``module.json`` and the figures (the math here never draws).

Modules
-------
==================  ==========================================================================
module              concept
==================  ==========================================================================
:mod:`.features`    the input features [r, f, df/dx], in order, with units
:mod:`.config`      :class:`TrainConfig` (paper values) and :func:`load_train_config`
:mod:`.dataset`     :class:`Dataset`: value-iteration policy points as training rows
:mod:`.support`     :class:`TrainingSupport`: the guard's stiffness envelope and loop-gain floor
:mod:`.checks`      validation of the arrays read from ``module.json``
:mod:`.module`      :class:`AdaptationModule`: NumPy / pure-Python serving, ``module.json``
:mod:`.quality`     :func:`evaluate_fit`: per-zone R², MAE, worst point
:mod:`.training`    JAX + optax training, leave-one-zone-out, :func:`jax_predict`
:mod:`.learned_gain` the learned controller's loop-gain network on the delay state: serving,
                    ``learned_gain.json`` (:class:`LearnedGainPolicy`, :class:`LearnedGain`)
:mod:`.closed_loop` its closed-loop training: a batched JAX model of the regulate phase over
                    randomised tissue and robots, evolution strategies (:func:`train_closed_loop`)
==================  ==========================================================================

The learned controller (issue 10) is a second learner beside the paper's module: the module
regresses value-iteration policies on [r, f, ŝ]; the learned gain is trained on the closed loop
itself, on dimensionless features of the delay state, for the improved loop with the predicted
error (see ``docs/learned.md``).

Decisions (the paper is terse; these are the readings implemented here)
-----------------------------------------------------------------------
* **"a batch size of 64 split up into 4 mini-batches"**: each optimizer step sees a batch of
  64 rows, split into 4 micro-batches of 16 whose gradients are averaged before one Adam update
  (gradient accumulation, ``micro_batch_mode = "accumulate"``, the default). The mean of four
  16-row mean gradients *is* the 64-row mean gradient, so this is exactly batch-64 training;
  the split is how the paper's implementation computed it (accumulation or 4 parallel workers),
  not a different algorithm. "Batch size 64" is then what it says: the rows behind one update,
  which also matches the epoch time quoted in the issue (one epoch = N/64 updates). The other
  reading, four sequential Adam updates on 16-row mini-batches (effective batch size 16, four
  times the updates), is available as ``micro_batch_mode = "sequential"``.
* **Architecture**: ``3 → 6 → 3 → 1`` (``hidden = [6, 3]``), ReLU on every node including the
  output, so Kp ≥ 0 by construction. Larger nets use the same code (``hidden = [32, 32]``).
  Measured on the default arm's value-iteration policies: the paper's net reaches R² 0.96-0.98
  per zone but cannot follow the V of Kp(x) down to 0 at the equilibrium (it bottoms out near
  0.03 m/(N·s)); ``[32, 32]`` reaches R² ≈ 0.996 and follows it. The default stays the paper's.
* **Standardization**: each feature is centred and scaled by its mean and standard deviation
  over the training rows (newtons against N/m differ by ~10³). The statistics are stored in
  ``module.json``. The label is divided by its root-mean-square (not centred: centring would
  break the ReLU output's Kp ≥ 0); since ReLU is positively homogeneous this is the same network
  with its last layer scaled, and it keeps Adam's step size meaningful for Kp ~ 10⁻² m/(N·s).
* **Initialization**: He-normal weights (the right scale for ReLU). A tiny ReLU net can start
  with a unit that is off for every input (a dead unit: zero gradient forever), so hidden layers
  are drawn data-aware: a layer is redrawn (deterministically, same generator) while one of its
  units is active on fewer than 5 % of the training inputs. The output bias starts at the mean
  label so the output unit starts alive. Dead units after training are counted and reported.
* **Precision**: training runs in float32 (JAX's default; float64 would need the process-wide
  ``jax_enable_x64`` switch and is not needed for a 49-parameter net). Inference runs in float64
  on the stored float32 weights; the two agree to ~1e-6 relative.
* **Determinism**: all randomness (initialization, per-epoch shuffling) comes from one
  ``numpy.random.Generator(seed)``; training runs on the CPU device, whose XLA kernels are
  deterministic, so the same seed gives bit-identical weights.
* **Epochs**: each epoch shuffles the rows and runs ``floor(N / batch_size)`` updates (the last
  partial batch is dropped; it is a different random remainder every epoch). The whole epoch,
  shuffled gather, ``lax.scan`` over batches and the end-of-epoch full-data loss, is one jitted
  call.
"""

from .._compat import moved_names
from .closed_loop import (
    ClosedLoopConfig,
    ClosedLoopResult,
    ControllerConstants,
    CostWeights,
    WorldRanges,
    Worlds,
    evaluate_against_constant,
    press_metrics,
    rollout,
    train_closed_loop,
)
from .config import TrainConfig, load_train_config
from .dataset import Dataset, SkippedPolicy, build_dataset
from .features import FEATURES, N_FEATURES
from .learned_gain import (
    LEARNED_FEATURES,
    LEARNED_GAIN_KIND,
    LEARNED_GAIN_SCHEMA_VERSION,
    N_LEARNED_FEATURES,
    LearnedGain,
    LearnedGainPolicy,
    learned_features,
    load_learned_gain,
)
from .module import KP_UNIT, MODULE_KIND, MODULE_SCHEMA_VERSION, AdaptationModule, load_module
from .quality import WorstPoint, ZoneFit, evaluate_fit
from .support import TrainingSupport
from .training import (
    LozoResult,
    Normalization,
    TrainResult,
    jax_predict,
    leave_one_zone_out,
    train_module,
)

# Private, imported by tests and benchmarks (and by the train step): re-exported explicitly.
from .training import _fit as _fit
from .training import _init_params as _init_params

__all__ = [
    "FEATURES",
    "KP_UNIT",
    "LEARNED_FEATURES",
    "LEARNED_GAIN_KIND",
    "LEARNED_GAIN_SCHEMA_VERSION",
    "MODULE_KIND",
    "MODULE_SCHEMA_VERSION",
    "N_FEATURES",
    "N_LEARNED_FEATURES",
    "AdaptationModule",
    "ClosedLoopConfig",
    "ClosedLoopResult",
    "ControllerConstants",
    "CostWeights",
    "Dataset",
    "LearnedGain",
    "LearnedGainPolicy",
    "LozoResult",
    "Normalization",
    "SkippedPolicy",
    "TrainConfig",
    "TrainResult",
    "TrainingSupport",
    "WorldRanges",
    "Worlds",
    "WorstPoint",
    "ZoneFit",
    "build_dataset",
    "evaluate_against_constant",
    "evaluate_fit",
    "jax_predict",
    "learned_features",
    "leave_one_zone_out",
    "load_learned_gain",
    "load_module",
    "load_train_config",
    "press_metrics",
    "rollout",
    "train_closed_loop",
    "train_module",
]

# The file step (train, write module.json, draw) is pipeline work, served at its old path.
__getattr__ = moved_names(__name__, {"TrainingRun": "adaptforce.pipeline.train",
                                     "train_from_file": "adaptforce.pipeline.train"})
