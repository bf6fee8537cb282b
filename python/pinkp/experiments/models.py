"""The experiment's models and presets: which configurations the paper's comparison trains.

Every model gets the preset's data, optimiser settings and training budget; they differ only
in the network (``[model] kind``) and in the loss weights:

- ``pinkp``: PINKP with the physics terms L_FK and L_DK; ``pinkp_no_physics``,
  ``pinkp_fk_only``, ``pinkp_dk_only``: the ablations (a zero weight switches a term off);
- the paper's buffer ablation: ``pinkp_no_buffer`` (the IMU inputs alone) and ``pinkp_clik_buffer``
  (trained and run on the buffer of closed-loop inverse kinematics on the IMUs,
  :mod:`pinkp.closed_loop` mode ``clik``), beside ``pinkp``'s refined buffer; and the
  physics ablation as the paper ran it, without the buffer (to isolate the losses):
  ``pinkp_no_buffer_no_physics``, ``pinkp_no_buffer_fk_only``, ``pinkp_no_buffer_dk_only``;
- ``lstm``, ``tcn``, ``tip``: the learned baselines (:mod:`pinkp.nets.sequence`), trained on
  the data terms alone, as in the paper (physics terms are PINKP's contribution).

Presets: ``quick`` is ``configs/quick.toml`` with 6 epochs (the learning rate halved every 2)
and without its closed-loop training rollouts (``closed_loop_fraction = 0``: they would about
triple every model's training time), sized so that the seven models of the paper's comparison
train and are evaluated in about an hour on 2 CPU cores; ``paper`` is ``configs/paper.toml``
(30 epochs, full stride).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pinkp.config import Config
from pinkp.errors import InputError

#: method -> (network kind, L_FK on, L_DK on, buffer: "loop" — the truth in training, the
#: closed loop at run time —, "none" or "clik")
MODELS: dict[str, tuple[str, bool, bool, str]] = {
    "pinkp": ("pinkp", True, True, "loop"),
    "pinkp_no_physics": ("pinkp", False, False, "loop"),
    "pinkp_fk_only": ("pinkp", True, False, "loop"),
    "pinkp_dk_only": ("pinkp", False, True, "loop"),
    "pinkp_no_buffer": ("pinkp", True, True, "none"),
    "pinkp_clik_buffer": ("pinkp", True, True, "clik"),
    "pinkp_no_buffer_no_physics": ("pinkp", False, False, "none"),
    "pinkp_no_buffer_fk_only": ("pinkp", True, False, "none"),
    "pinkp_no_buffer_dk_only": ("pinkp", False, True, "none"),
    "lstm": ("lstm", False, False, "loop"),
    "tcn": ("tcn", False, False, "loop"),
    "tip": ("tip", False, False, "loop"),
}

#: What each buffer kind is evaluated with (pinkp.evaluate.BUFFERS): a network without a
#: buffer needs no loop, CLIK's is its own loop.
EVALUATED_BUFFERS = {
    "loop": ("truth", "predicted", "refined"),
    "none": ("truth",),
    "clik": ("truth", "clik"),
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
    kind, fk, dk, buffer = MODELS[method]
    config.model.kind = kind
    if buffer == "none":
        config.model.use_buffer = False
        config.data.buffer_noise = config.data.buffer_noise_sdot = 0.0
    elif buffer == "clik":  # every window reads the CLIK buffer it will run on
        config.data.closed_loop_mode, config.data.closed_loop_from = "clik", 1
        config.data.closed_loop_fraction, config.data.buffer_noise = 1.0, 0.0
    # The comparison is of the paper's four-input networks, trained alike: none is told where
    # its buffer comes from or gates its offsets (the baselines cannot).
    config.model.buffer_source = config.model.motion_gate = False
    base = Config.load(name).loss
    config.loss.fk, config.loss.dk = (base.fk if fk else 0.0), (base.dk if dk else 0.0)
    return config
