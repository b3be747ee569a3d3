"""A gain policy from its short text form (the CLI's ``--gain``).

This is pipeline work: it loads a ``policies.npz`` or a ``module.json`` and wraps it in one of
the controller's gain policies (:mod:`adaptforce.control.gains`).
"""

from __future__ import annotations

from ..adaptation import AdaptationModule, LearnedGain, load_learned_gain
from ..control.config import ControllerConfig
from ..control.gains import FixedGain, GainPolicy, ModuleGain, SmithGain, StiffnessScheduledGain, TabularGain
from ..errors import InputError
from ..value_iteration import load_policies


def gain_from_spec(spec: str, *, zone: str | None = None, controller: ControllerConfig | None = None) -> GainPolicy:
    """A gain policy from a short text form (the CLI's ``--gain``).

    ``fixed:KP``
        :class:`FixedGain` with Kp [m/(N·s)], for example ``fixed:0.002``.
    ``scheduled:T``
        :class:`StiffnessScheduledGain` with time constant T [s], for example ``scheduled:0.05``.
    ``smith:K``
        :class:`SmithGain` with margin κ in (0, 2), for example ``smith:0.4`` (the controller
        then acts on the predicted error).
    ``tabular:POLICIES.npz`` or ``tabular:POLICIES.npz@ZONE``
        :class:`TabularGain` from a ``policies.npz`` for ZONE (default: ``zone``, else the first).
    ``module:MODULE.json``
        :class:`ModuleGain` with a trained adaptation module.
    ``learned:LEARNED_GAIN.json``
        The learned controller's gain (:class:`~adaptforce.adaptation.LearnedGain`, from
        ``adaptforce learn``), for the default robot's speed limit and noise; the controller then
        acts on the predicted error.
    """
    kind, _, arg = spec.partition(":")
    kind = kind.strip().lower()
    if not arg:
        raise InputError(f"--gain {spec!r}: expected KIND:VALUE (fixed:KP, scheduled:T, smith:K, "
                         "tabular:FILE[@ZONE], module:FILE, learned:FILE)")
    if kind in ("fixed", "scheduled", "smith"):
        try:
            value = float(arg)
        except ValueError:
            raise InputError(f"--gain {spec!r}: {arg!r} is not a number") from None
        if kind == "smith":
            return SmithGain(value)
        return FixedGain(value) if kind == "fixed" else StiffnessScheduledGain(value)
    if kind == "tabular":
        path, _, z = arg.partition("@")
        ps = load_policies(path)
        name = z or zone
        if name is not None and name not in ps.zones:
            if z:
                raise InputError(f"--gain {spec!r}: no policy for zone {name!r} (zones: {', '.join(ps.zones)})")
            name = None  # the simulated zone is not in the table: say which one is used
        return TabularGain(ps, name if name is not None else ps.zones[0])
    if kind == "module":
        return ModuleGain(AdaptationModule.load(arg))
    if kind == "learned":
        cfg = controller or ControllerConfig().resolved()
        return LearnedGain.for_config(load_learned_gain(arg), cfg)
    raise InputError(f"--gain {spec!r}: unknown kind {kind!r} "
                     "(choose fixed, scheduled, smith, tabular, module or learned)")
