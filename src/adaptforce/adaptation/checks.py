"""Validation of the arrays read from ``module.json`` and ``learned_gain.json`` (shared by the
module, its support and the learned gain)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ArtifactError


def _check_array(value: Any, shape: tuple[int, ...], where: str) -> NDArray[np.float64]:
    """A finite float array of exactly ``shape`` from plain (JSON) data, else ArtifactError."""

    def plain_numbers(v: Any) -> bool:
        if isinstance(v, list):
            return all(plain_numbers(e) for e in v)
        return isinstance(v, int | float) and not isinstance(v, bool)

    if value is None:
        raise ArtifactError(f"{where} is missing")
    if isinstance(value, np.ndarray):
        arr = value.astype(float)
    else:
        if not plain_numbers(value if isinstance(value, list) else [value]):
            raise ArtifactError(f"{where} must contain only numbers")
        try:
            arr = np.asarray(value, dtype=float)
        except ValueError:  # ragged nested lists
            raise ArtifactError(f"{where} is not a rectangular array") from None
    if arr.shape != shape:
        raise ArtifactError(f"{where} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ArtifactError(f"{where} has non-finite values")
    return arr


def check_mlp_layers(weights: Any, biases: Any, n_inputs: int,
                     output: str) -> tuple[tuple[NDArray[np.float64], ...], tuple[NDArray[np.float64], ...]]:
    """The layers of a one-output MLP as float arrays, checked: shapes chain from ``n_inputs``
    features to one output (named ``output`` in the message), and every value is finite.

    Returns
    -------
    weights, biases : tuples of arrays (n_in, n_out) and (n_out,)

    Raises
    ------
    ArtifactError
        Naming the layer and what is wrong with it.
    """
    ws = tuple(np.asarray(w, dtype=float) for w in weights)
    bs = tuple(np.asarray(b, dtype=float) for b in biases)
    if not ws or len(ws) != len(bs):
        raise ArtifactError(f"layers: {len(ws)} weight matrices but {len(bs)} bias vectors")
    n_in = n_inputs
    for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
        if w.ndim != 2 or w.shape[0] != n_in:
            raise ArtifactError(f"layer {i}: weights have shape {w.shape}, expected ({n_in}, n_out)")
        if b.shape != (w.shape[1],):
            raise ArtifactError(f"layer {i}: bias has shape {b.shape}, expected ({w.shape[1]},)")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ArtifactError(f"layer {i}: non-finite weights")
        n_in = w.shape[1]
    if n_in != 1:
        raise ArtifactError(f"the last layer has {n_in} outputs, expected 1 ({output})")
    return ws, bs
