"""The experiment's models and presets: which configurations the paper's comparison trains.

Every model gets the preset's data, optimiser settings and training budget; they differ only
in the network (``[model] kind``) and in the loss weights:

- ``pinkp``: PINKP with the physics terms L_FK and L_DK; ``pinkp_no_physics``,
  ``pinkp_fk_only``, ``pinkp_dk_only``: the ablations (a zero weight switches a term off);
- ``lstm``, ``tcn``, ``tip``: the learned baselines (:mod:`pinkp.nets.sequence`), trained on
  the data terms alone, as in the paper (physics terms are PINKP's contribution).

Presets: ``quick`` is ``configs/quick.toml`` with 6 epochs (the learning rate halved every 2)
and without its closed-loop training rollouts (``closed_loop_fraction = 0``: they would about
triple every model's training time), sized so that all seven models train and are evaluated
in under 45 minutes on 2 CPU cores; ``paper`` is ``configs/paper.toml`` (30 epochs, full
stride).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pinkp.config import Config
from pinkp.errors import InputError

#: method -> (network kind, L_FK on, L_DK on)
MODELS: dict[str, tuple[str, bool, bool]] = {
    "pinkp": ("pinkp", True, True),
    "pinkp_no_physics": ("pinkp", False, False),
    "pinkp_fk_only": ("pinkp", True, False),
    "pinkp_dk_only": ("pinkp", False, True),
    "lstm": ("lstm", False, False),
    "tcn": ("tcn", False, False),
    "tip": ("tip", False, False),
}

#: preset -> (shipped config, overrides of [optim], overrides of [data])
PRESETS: dict[str, tuple[str, dict[str, int], dict[str, float]]] = {
    "quick": ("quick", {"epochs": 6, "step_size": 2}, {"closed_loop_fraction": 0.0}),
    "paper": ("paper", {}, {}),
}

#: The baselines that hold or extrapolate the last true state (no training).
REFERENCE_METHODS = ("hold", "constant_velocity")


def model_config(
    preset: str,
    method: str,
    folders: Sequence[Path] = (),
    optim: dict[str, int] | None = None,
) -> Config:
    """The training configuration of ``method`` under ``preset``; ``folders`` replace the
    default synthetic dataset, ``optim`` overrides the preset's ``[optim]`` values (for
    smoke runs)."""
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r} (presets: {', '.join(PRESETS)})")
    if method not in MODELS:
        raise InputError(f"unknown method {method!r} (methods: {', '.join(MODELS)})")
    name, overrides, data = PRESETS[preset]
    config = Config.load(name)
    for key, value in {**overrides, **(optim or {})}.items():
        setattr(config.optim, key, value)
    for key, value in data.items():
        setattr(config.data, key, value)
    if folders:
        config.data.folder, config.data.folders = "", [str(Path(f).resolve()) for f in folders]
    kind, fk, dk = MODELS[method]
    config.model.kind = kind
    # The comparison is of the paper's four-input networks, trained alike: none is told where
    # its buffer comes from or gates its offsets (the baselines cannot).
    config.model.buffer_source = config.model.motion_gate = False
    base = Config.load(name).loss
    config.loss.fk, config.loss.dk = (base.fk if fk else 0.0), (base.dk if dk else 0.0)
    return config
