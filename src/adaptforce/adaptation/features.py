"""The network's input features, in order, with their units: the contract between training and serving."""

from __future__ import annotations

#: The input features, in order: (name, unit, meaning). ``predict`` takes them in this order.
FEATURES: tuple[tuple[str, str, str], ...] = (
    ("reference_N", "N", "reference force r"),
    ("force_N", "N", "measured contact force f"),
    ("stiffness_N_m", "N/m", "detected tissue stiffness s = df/dx"),
)
N_FEATURES = len(FEATURES)
