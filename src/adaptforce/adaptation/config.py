"""How the adaptation module is trained: :class:`TrainConfig` (paper values) and its TOML loader."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ..config import from_mapping, load_config, param, to_dict
from ..errors import InputError
from .features import N_FEATURES


@dataclass(frozen=True)
class TrainConfig:
    """How the adaptation module is trained. Paper values are the defaults.

    Loaded from a flat TOML table with :func:`adaptforce.config.load_config`, for example::

        hidden = [6, 3]
        epochs = 200
        learning_rate = 1e-4
        batch_size = 64
        micro_batches = 4
        micro_batch_mode = "accumulate"
        seed = 0
        leave_one_zone_out = true
    """

    hidden: tuple[int, ...] = param((6, 3), doc="hidden layer widths; paper: 3 → 6 → 3 → 1", ge=1, le=4096)
    epochs: int = param(200, doc="passes over the training rows", ge=1, le=1_000_000)
    learning_rate: float = param(1e-4, doc="Adam step size", gt=0.0, le=1.0)
    batch_size: int = param(64, doc="rows behind one optimizer update", ge=1, le=1_000_000)
    micro_batches: int = param(4, doc="the batch is split into this many equal micro-batches", ge=1, le=1_000_000)
    micro_batch_mode: Literal["accumulate", "sequential"] = param(
        "accumulate",
        doc="'accumulate': average the micro-batch gradients, one update per batch (paper reading); "
        "'sequential': one update per micro-batch",
    )
    seed: int = param(0, doc="seed of initialization and shuffling", ge=0, le=2**32 - 1)
    leave_one_zone_out: bool = param(True, doc="also train n − 1 zone models to measure generalization")

    def __post_init__(self) -> None:
        if not self.hidden:
            raise InputError("hidden must list at least one hidden layer width")
        if self.batch_size % self.micro_batches:
            raise InputError(
                f"batch_size = {self.batch_size} must be a multiple of micro_batches = {self.micro_batches}"
            )

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        """All layer widths, input and output included (paper: ``(3, 6, 3, 1)``)."""
        return (N_FEATURES, *self.hidden, 1)


def load_train_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """A :class:`TrainConfig` from a TOML file (or the defaults), then ``overrides`` on top.

    Both are validated key by key; an error names the file (or "command line") and the key.
    """
    cfg = load_config(TrainConfig, path)
    if overrides:
        cfg = from_mapping(TrainConfig, {**to_dict(cfg), **overrides}, where="command line:")
    return cfg
