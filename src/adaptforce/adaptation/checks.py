"""Validation of the arrays read from ``module.json`` (shared by the module and its support)."""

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
