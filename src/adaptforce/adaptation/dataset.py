"""The training rows: value-iteration policy points as features ``[r, f, df/dx]`` and Kp labels."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..value_iteration import PolicySet


@dataclass(frozen=True)
class SkippedPolicy:
    """A (zone, reference) policy left out of the dataset, and why."""

    zone: str
    reference_N: float
    reason: str


@dataclass(frozen=True)
class Dataset:
    """Training rows built from value-iteration policies (paper §II-D).

    Attributes
    ----------
    features : array (n, 3)
        ``[reference_N, force_N, stiffness_N_m]`` per row: r [N], f(x) [N], df/dx(x) [N/m].
    kp : array (n,)
        Label: the optimal gain at that point [m/(N·s)].
    zone_index : int array (n,)
        Index into ``zones`` of the zone each row came from.
    reference_index : int array (n,)
        Index into ``references_N`` of each row's reference.
    x_m : array (n,)
        Depth of each row [m] (not a feature; kept for plots and diagnostics).
    zones : tuple of str
        Zone names of the policy set.
    references_N : array (n_r,)
        Reference forces of the policy set [N].
    skipped : tuple of SkippedPolicy
        Policies left out (unreachable, unconverged, non-finite).
    """

    features: NDArray[np.float64]
    kp: NDArray[np.float64]
    zone_index: NDArray[np.int64]
    reference_index: NDArray[np.int64]
    x_m: NDArray[np.float64]
    zones: tuple[str, ...]
    references_N: NDArray[np.float64]
    skipped: tuple[SkippedPolicy, ...] = ()

    def __len__(self) -> int:
        return int(self.kp.shape[0])

    def subset(self, mask: NDArray[np.bool_]) -> Dataset:
        """The rows where ``mask`` is true (zones and references are kept whole)."""
        return dataclasses.replace(
            self,
            features=self.features[mask],
            kp=self.kp[mask],
            zone_index=self.zone_index[mask],
            reference_index=self.reference_index[mask],
            x_m=self.x_m[mask],
        )

    @property
    def present_zones(self) -> tuple[int, ...]:
        """Indices of the zones that have at least one row."""
        return tuple(int(z) for z in np.unique(self.zone_index))


def build_dataset(policy_set: PolicySet) -> Dataset:
    """Turn every usable policy point into a training row.

    Parameters
    ----------
    policy_set : PolicySet
        Policies ``kp[z, r, x]`` on the depth grid ``x_m`` with each zone's tissue model.

    Returns
    -------
    Dataset
        One row per (zone, reference, depth) of every policy that is reachable, converged and
        finite; features ``[r, f(x), df/dx(x)]`` in (N, N, N/m), label Kp in m/(N·s).

    Raises
    ------
    InputError
        When no policy is usable.
    """
    ps = policy_set
    x = np.asarray(ps.x_m, dtype=float)
    feats, labels, zi, ri, xs = [], [], [], [], []
    skipped: list[SkippedPolicy] = []
    for z, (name, model) in enumerate(zip(ps.zones, ps.models, strict=True)):
        force = model.force(x)
        stiffness = model.stiffness(x)
        for r, ref in enumerate(ps.references_N):
            kp = np.asarray(ps.kp[z, r], dtype=float)
            reason = None
            if not bool(ps.reachable[z, r]):
                reason = "unreachable inside the depth grid"
            elif not bool(ps.converged[z, r]):
                reason = f"not converged ({ps.stop_reason[z, r]})"
            elif not np.all(np.isfinite(kp)):
                reason = "non-finite gains"
            if reason is not None:
                skipped.append(SkippedPolicy(name, float(ref), reason))
                continue
            feats.append(np.column_stack([np.full_like(x, float(ref)), force, stiffness]))
            labels.append(kp)
            zi.append(np.full(x.shape, z, dtype=np.int64))
            ri.append(np.full(x.shape, r, dtype=np.int64))
            xs.append(x)
    if not feats:
        total = len(ps.zones) * len(ps.references_N)
        raise InputError(f"no usable policies: all {total} are unreachable, unconverged or non-finite")
    return Dataset(
        features=np.concatenate(feats),
        kp=np.concatenate(labels),
        zone_index=np.concatenate(zi),
        reference_index=np.concatenate(ri),
        x_m=np.concatenate(xs),
        zones=tuple(ps.zones),
        references_N=np.asarray(ps.references_N, dtype=float),
        skipped=tuple(skipped),
    )
