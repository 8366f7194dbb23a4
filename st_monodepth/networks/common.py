"""What every part of the network shares: validation, seeded initialisers, layer groups."""
from __future__ import annotations

import keras
import numpy as np

from ..config import (ARCHS, FC_ACTIVATIONS, INTRINSICS_HEADS, INTRINSICS_MODES, MOTION_FEATURES,
                      MOTION_PAIRS, ModelConfig, check_shared_encoder_options, scaled_widths)


def validate(cfg: ModelConfig, height: int | None, width: int | None) -> None:
    """Raise ``ValueError`` naming the setting for an unbuildable config or input size."""
    if cfg.arch not in ARCHS:
        raise ValueError(f"model.arch must be one of {ARCHS}, got {cfg.arch!r}")
    n = cfg.num_blocks
    if n < 1:
        raise ValueError(f"model.num_blocks must be >= 1, got {n}")
    if len(cfg.encoder_kernels) < n:
        raise ValueError(f"model.num_blocks={n} but only {len(cfg.encoder_kernels)} encoder "
                         f"kernels are configured")
    scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)  # raises if too few widths
    if not 1 <= cfg.num_scales <= n:
        raise ValueError(f"model.num_scales={cfg.num_scales} must be between 1 and "
                         f"num_blocks={n} (one decoder level per scale)")
    if cfg.arch == "separate" and len(cfg.pose_cnn_widths) != len(cfg.pose_cnn_kernels):
        raise ValueError(f"model.pose_cnn_widths ({len(cfg.pose_cnn_widths)}) and "
                         f"pose_cnn_kernels ({len(cfg.pose_cnn_kernels)}) differ in length")
    for name, (lo, hi) in (("init_fx_range", cfg.init_fx_range),
                           ("init_fy_range", cfg.init_fy_range)):
        if not 0 < lo <= hi:
            raise ValueError(f"model.{name}={(lo, hi)} must satisfy 0 < low <= high")
    for name, (lo, hi) in (("init_x0_range", cfg.init_x0_range),
                           ("init_y0_range", cfg.init_y0_range)):
        if not lo <= hi:
            raise ValueError(f"model.{name}={(lo, hi)} must satisfy low <= high")
    if cfg.intrinsics not in INTRINSICS_MODES:
        raise ValueError(f"model.intrinsics must be one of {INTRINSICS_MODES}, got "
                         f"{cfg.intrinsics!r}")
    if cfg.intrinsics == "calibrated" and (len(cfg.calibration) != 4
                                           or min(cfg.calibration[:2]) <= 0):
        raise ValueError("model.intrinsics=calibrated needs model.calibration = (fx/W, fy/H, "
                         "x0/W, y0/H) with positive focal lengths (the trainer sets it from the "
                         f"dataset's calibration), got {tuple(cfg.calibration)}")
    validate_intrinsics_head(cfg)
    factor = 2 ** n
    for name, size in (("height", height), ("width", width)):
        if size is not None and (int(size) <= 0 or int(size) % factor != 0):
            raise ValueError(
                f"input {name} {size} is not divisible by 2**num_blocks = 2**{n} = {factor}: "
                f"each of the {n} encoder blocks halves the resolution and the decoder's "
                f"max-unpooling needs exact halves (try {max(factor, int(size) // factor * factor)})")


def validate_intrinsics_head(cfg: ModelConfig) -> None:
    """Raise ``ValueError`` for an unknown head, per_sequence with calibrated K, or a
    per_sequence model without a calibration list (or with a repeated date)."""
    if cfg.intrinsics_head not in INTRINSICS_HEADS:
        raise ValueError(f"model.intrinsics_head must be one of {INTRINSICS_HEADS}, got "
                         f"{cfg.intrinsics_head!r}")
    if cfg.intrinsics_head != "per_sequence":
        return
    if cfg.intrinsics == "calibrated":
        raise ValueError("model.intrinsics_head=per_sequence learns K; it cannot be combined "
                         "with model.intrinsics=calibrated")
    dates = tuple(cfg.calibration_dates)
    if not dates:
        raise ValueError("model.intrinsics_head=per_sequence needs model.calibration_dates, "
                         "one per learned K (the trainer sets them from the training split's "
                         "drive dates)")
    if len(set(dates)) != len(dates):
        raise ValueError(f"model.calibration_dates lists a date twice: {list(dates)}")


def validate_motion(cfg: ModelConfig) -> None:
    """Raise ``ValueError`` for an unknown ``motion_features``, ``motion_pair`` or
    ``fc_activation``, a negative code width, or a gradient share or pair mode that needs the
    shared encoder on an arch without one (or a negative share)."""
    for key, allowed in (("motion_features", MOTION_FEATURES), ("motion_pair", MOTION_PAIRS),
                         ("fc_activation", FC_ACTIVATIONS)):
        if getattr(cfg, key) not in allowed:
            raise ValueError(f"model.{key} must be one of {allowed}, got "
                             f"{getattr(cfg, key)!r}")
    if int(cfg.motion_code_channels) < 0:
        raise ValueError(f"model.motion_code_channels must be >= 0 (0 = keep the bottleneck's "
                         f"channels), got {cfg.motion_code_channels}")
    check_shared_encoder_options(cfg)


def softplus_inverse(y) -> np.ndarray:
    """x with softplus(x) = y, for y > 0 (stable for small and large y)."""
    y = np.asarray(y, np.float64)
    return y + np.log(-np.expm1(-y))


class Seeds:
    """Distinct, reproducible integer seeds for the initialisers of one model.

    Keras 3 initialisers with the same integer seed draw the same values, so every layer gets
    its own; ``None`` leaves them unseeded (Keras' global seed, e.g. set_random_seed). The
    layers must ask in a fixed order: it is what makes a seed give the same network (the
    order is the one of the subclassed model this replaced, so old seeds keep their weights).
    """

    def __init__(self, seed: int | None):
        self.seed, self.count = seed, 0

    def __call__(self) -> int | None:
        if self.seed is None:
            return None
        self.count += 1
        return (int(self.seed) * 1_000_003 + self.count * 7_919) % (2 ** 31 - 1)


def he(seeds: Seeds, transposed: bool = False, sparsity: float = 1.0):
    """He-normal for ReLU with the fan-in a layer really sees.

    Keras computes a Conv2DTranspose kernel's "fan_in" from its *output* channels; the true
    fan-in of a stride-1 transposed conv is k*k*in_channels, which Keras calls fan_out.
    ``sparsity`` is the fraction of non-zero inputs (1/4 after a 2x2 unpool or inside a
    stride-2 transposed conv), which scales the effective fan-in."""
    return keras.initializers.VarianceScaling(
        scale=2.0 / sparsity, mode="fan_out" if transposed else "fan_in",
        distribution="truncated_normal", seed=seeds())


def keep(owner: keras.layers.Layer, layers, attrs=None) -> tuple:
    """Attach each sub-layer as its own attribute (``attrs``, default the layer names) and
    return them as a tuple for ordered use.

    Keras 3 follows layers kept in lists, but tf.train.Checkpoint (the trainer's checkpoints)
    does not: a list attribute's layers would be silently left out of every checkpoint. One
    attribute per layer also gives readable checkpoint keys (model/encoder/block1_conv_s2/...).
    ``attrs`` exists because layer names must be unique within a functional model while the
    checkpoint keys of the three FC groups repeat (translation_head/fc1, rotation_head/fc1).
    """
    layers = tuple(layers)
    attrs = [layer.name for layer in layers] if attrs is None else list(attrs)
    for attr, layer in zip(attrs, layers):
        setattr(owner, attr, layer)
    return layers


class LayerGroup(keras.layers.Layer):
    """One part of the network (encoder, decoder, pose CNN, an FC group): its Keras layers
    and a method that wires them (``encode``, ``decode``, ...), but no ``call``.

    The functional models are built by applying those methods to symbolic inputs, so every
    layer is its own node in them (and its own line in ``summary()``); the same methods
    accept real tensors. The group is what keeps the checkpoint keys of the former layer
    subclasses (model/encoder/block1_conv_s2/...) and their variable order, which the
    trainer's per-group optimisers follow; ``trainable_variables`` is the parameter group.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.built = True   # no variables of its own; its layers build when first wired
