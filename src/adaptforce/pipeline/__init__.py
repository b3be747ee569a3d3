"""The pipeline layer: one step function per arrow of the pipeline.

Each step loads its inputs, calls the math (:mod:`adaptforce.indentation`,
:mod:`adaptforce.value_iteration`, :mod:`adaptforce.adaptation`, :mod:`adaptforce.evaluation`,
:mod:`adaptforce.loop`), writes the artifacts and draws the figures. The math never draws;
this layer and the report do. The CLI commands are thin wrappers over these functions.

=====================  ==========================================================
module                 step
=====================  ==========================================================
:mod:`.fit`            indentation CSVs → ``models.json`` + Fig. 6
:mod:`.solve`          ``models.json`` → ``policies.npz`` + Fig. 7
:mod:`.train`          ``policies.npz`` → ``module.json`` + training figures
:mod:`.learn`          closed-loop training of the learned controller → ``learned_gain.json``
:mod:`.evaluate`       every controller on the same presses → ``metrics.json`` + figures
:mod:`.run`            one logged run on any backend → ``episode.csv`` + ``run.json``
:mod:`.gains`          a gain policy from its short text form (``--gain``)
=====================  ==========================================================
"""
