"""The depth / egomotion / intrinsics network of Chen et al. (IROS 2021), combined and separate.

Two architectures share the depth encoder-decoder and the three fully connected head groups:

* ``combined`` (the paper's Fig. 2/3): the depth encoder is also the pose/intrinsics encoder.
  The heads read the global-average-pooled bottlenecks of the target t and a source t',
  concatenated (``2 * C_N`` features).
* ``separate`` (the paper's baseline): a 7-layer SfMLearner-style CNN on the channel-stacked
  pair (t, t') feeds the heads (its global-average-pooled output, ``C_pose`` features).

Depth network (details, costs and the paper's numbers in docs/architecture.md). With block
widths ``C_1..C_N`` and kernels ``k_1..k_N``:

* Encoder block i: conv ``k_i`` stride 2 ``C_{i-1} -> C_i`` + ReLU, conv ``k_i`` stride 1
  ``C_i -> C_i`` + ReLU, zero ("same") padding, exactly as in the paper. The pooling indices
  the decoder needs are the 2x2 maxima of each block's stride-1 pre-activation ``q_i`` (before
  the ReLU; ReLU is monotonic, so the maxima are the same but there are no ties among zeros),
  kept as a boolean mask (:mod:`st_monodepth.layers`: XLA- and LiteRT-friendly, tie rule
  there). They cost one max pool and one comparison per block and no convolution.
* Decoder block i (mirrors encoder block i, from ``H_i`` back to ``H_{i-1}``): transposed conv
  ``k_i`` stride 1 ``C_i -> C_{i-1}`` + ReLU (mirrors the stride-1 conv), then an *index-guided
  stride-2 transposed conv* (mirrors the strided conv): max-unpool with the indices of
  ``q_{i-1}`` followed by a stride-1 transposed conv ``C_{i-1} -> C_{i-1}`` + ReLU. A stride-2
  transposed convolution is exactly "insert zeros at fixed positions, then convolve"; here the
  zeros go everywhere except at the encoder's maxima (SegNet). Block 1 has no stride-1
  encoder map at full resolution to take indices from (its input is the image), so it uses a
  plain stride-2 transposed conv to a width of ``max(4, C_1 // 2)``.
* Disparities at ``num_scales`` scales (1, 1/2, 1/4, 1/8): 3x3 conv to 2 channels,
  ``max_disparity * sigmoid``. As in monodepth, each coarser disparity is passed up: it is
  concatenated (nearest-upsampled where needed) to the input of the layer that produces the
  next finer feature map.

All convolutions and hidden FC layers are He-initialised for ReLU with the fan-in they really
see; the output layers run in float32 under mixed precision.

Every op of the network has an XLA kernel and a LiteRT builtin (no argmax pooling, no
scatter), so it can be compiled with ``jit_compile=True`` and converted without Flex ops.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import keras
import numpy as np
import tensorflow as tf

from .geometry import rotation_matrix as _rotation_matrix
from .config import ModelConfig, scaled_widths
from .layers import MaxPoolMask, MaskedUnpool

__all__ = ["STMonoDepth", "build_model", "count_parameters", "forward_gflops",
           "flops_breakdown", "architecture_plan", "motion_feature_width", "profiled_flops",
           "ARCHS", "MOTION_FEATURES", "PARAMETER_GROUPS"]

ARCHS = ("combined", "separate")
MOTION_FEATURES = ("flatten", "gap")
# "motion_code" (the combined arch's optional 1x1 conv shared by the three FC groups) and
# "pose_cnn" (separate) exist only when the model has them.
PARAMETER_GROUPS = ("encoder", "decoder", "translation", "rotation", "intrinsics",
                    "motion_code", "pose_cnn")
_HEADS = ("translation", "rotation", "intrinsics")
_HEAD_SIZES = {"translation": 3, "rotation": 3, "intrinsics": 4}
_DISP_KERNEL = 3


# --------------------------------------------------------------------------------------------
# Shapes and validation
# --------------------------------------------------------------------------------------------
def _validate(cfg: ModelConfig, height: int | None, width: int | None) -> None:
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
    factor = 2 ** n
    for name, size in (("height", height), ("width", width)):
        if size is not None and (int(size) <= 0 or int(size) % factor != 0):
            raise ValueError(
                f"input {name} {size} is not divisible by 2**num_blocks = 2**{n} = {factor}: "
                f"each of the {n} encoder blocks halves the resolution and the decoder's "
                f"max-unpooling needs exact halves (try {max(factor, int(size) // factor * factor)})")


def _dim(x: tf.Tensor, axis: int):
    """Static size of an axis if known, else the dynamic one (keeps reshapes shape-inferable)."""
    static = x.shape[axis]
    return static if static is not None else tf.shape(x)[axis]


def _softplus_inverse(y: np.ndarray) -> np.ndarray:
    """x with softplus(x) = y, for y > 0 (stable for small and large y)."""
    y = np.asarray(y, np.float64)
    return y + np.log(-np.expm1(-y))


class _Seeds:
    """Distinct, reproducible integer seeds for the initialisers of one model.

    Keras 3 initialisers with the same integer seed draw the same values, so every layer gets
    its own; ``None`` leaves them unseeded (Keras' global seed, e.g. set_random_seed)."""

    def __init__(self, seed: int | None):
        self.seed, self.count = seed, 0

    def __call__(self) -> int | None:
        if self.seed is None:
            return None
        self.count += 1
        return (int(self.seed) * 1_000_003 + self.count * 7_919) % (2 ** 31 - 1)


def _he(seeds: _Seeds, transposed: bool = False, sparsity: float = 1.0):
    """He-normal for ReLU with the fan-in a layer really sees.

    Keras computes a Conv2DTranspose kernel's "fan_in" from its *output* channels; the true
    fan-in of a stride-1 transposed conv is k*k*in_channels, which Keras calls fan_out.
    ``sparsity`` is the fraction of non-zero inputs (1/4 after a 2x2 unpool or inside a
    stride-2 transposed conv), which scales the effective fan-in."""
    return keras.initializers.VarianceScaling(
        scale=2.0 / sparsity, mode="fan_out" if transposed else "fan_in",
        distribution="truncated_normal", seed=seeds())


def _keep(owner: keras.layers.Layer, layers) -> tuple:
    """Attach each sub-layer as its own attribute (named after the layer) and return them as
    a tuple for ordered use.

    Keras 3 follows layers kept in lists, but tf.train.Checkpoint (the trainer's checkpoints)
    does not: a list attribute's layers would be silently left out of every checkpoint. One
    attribute per layer also gives readable checkpoint keys (model/encoder/block1_conv_s2/...).
    """
    layers = tuple(layers)
    for layer in layers:
        setattr(owner, layer.name, layer)
    return layers


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
class DepthEncoder(keras.layers.Layer):
    """``num_blocks`` blocks of (conv stride 2 + ReLU, conv stride 1 + ReLU).

    ``call(images [N, H, W, 3], with_indices=True)`` returns ``(latent, skips)``: ``latent``
    ``[N, H/2^n, W/2^n, C_n]`` and, per block i = 1..n-1, the max-pooling mask (the SegNet
    "indices", see :mod:`st_monodepth.layers`) of that block's stride-1 pre-activation,
    ``[N, H/2^i, W/2^i, C_i]`` bool (empty list when ``with_indices=False``, e.g. for the
    motion-only path).
    """

    def __init__(self, widths, kernels, seeds: _Seeds, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        strided, convs = [], []
        for i, (c, k) in enumerate(zip(self.widths, self.kernels), start=1):
            strided.append(keras.layers.Conv2D(
                c, k, strides=2, padding="same", activation="relu",
                kernel_initializer=_he(seeds), name=f"block{i}_conv_s2"))
            # No activation here: the pre-activation is what the max-pool mask reads.
            convs.append(keras.layers.Conv2D(
                c, k, strides=1, padding="same", kernel_initializer=_he(seeds),
                name=f"block{i}_conv_s1"))
        self.strided, self.convs = _keep(self, strided), _keep(self, convs)
        self.pools = _keep(self, [MaxPoolMask(name=f"block{i}_maxmask")
                                  for i in range(1, len(self.widths))])

    def call(self, images, with_indices: bool = True):
        x, skips = images, []
        last = len(self.widths) - 1
        for i, (strided, conv) in enumerate(zip(self.strided, self.convs)):
            pre = conv(strided(x))
            if with_indices and i < last:
                _, mask = self.pools[i](pre)
                skips.append(mask)
            x = keras.ops.relu(pre)
        return x, skips


class DepthDecoder(keras.layers.Layer):
    """Transposed-conv blocks mirroring the encoder, SegNet unpooling, sigmoid disparities.

    ``call(latent, skips)`` with the encoder's outputs returns ``num_scales`` disparities
    ``[N, H/2^s, W/2^s, 2]`` (float32, in ``(0, max_disparity)``), finest first.
    """

    def __init__(self, widths, kernels, num_scales: int, max_disparity: float, seeds: _Seeds,
                 init_disparity: float = 0.02, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        self.num_scales, self.max_disparity = int(num_scales), float(max_disparity)
        if not 0.0 < init_disparity < max_disparity:
            raise ValueError(f"model.init_disparity={init_disparity} must lie in (0, "
                             f"max_disparity={max_disparity})")
        ratio = init_disparity / max_disparity
        self.init_logit = float(np.log(ratio / (1.0 - ratio)))
        n = len(self.widths)
        self.out_widths = _decoder_out_widths(self.widths)
        reduce, expand, unpools = [], [], []
        for i in range(n, 0, -1):                      # decoder block i: H_i -> H_{i-1}
            c_out, k = self.out_widths[i - 1], self.kernels[i - 1]
            reduce.append(keras.layers.Conv2DTranspose(
                c_out, k, strides=1, padding="same", activation="relu",
                kernel_initializer=_he(seeds, transposed=True), name=f"block{i}_deconv_s1"))
            if i > 1:
                unpools.append(MaskedUnpool(name=f"block{i}_unpool"))
                expand.append(keras.layers.Conv2DTranspose(
                    c_out, k, strides=1, padding="same", activation="relu",
                    kernel_initializer=_he(seeds, transposed=True, sparsity=0.25),
                    name=f"block{i}_unpool_deconv"))
            else:
                expand.append(keras.layers.Conv2DTranspose(
                    c_out, k, strides=2, padding="same", activation="relu",
                    kernel_initializer=_he(seeds, transposed=True, sparsity=0.25),
                    name=f"block{i}_deconv_s2"))
        self.reduce, self.expand = _keep(self, reduce), _keep(self, expand)
        self.unpools = _keep(self, unpools)
        # Sigmoid outputs in float32 whatever the policy: the losses need the precision.
        self.heads = _keep(self, [keras.layers.Conv2D(
            2, _DISP_KERNEL, padding="same", dtype="float32",
            kernel_initializer=keras.initializers.GlorotUniform(seed=seeds()),
            bias_initializer=keras.initializers.Constant(self.init_logit),
            name=f"disp{s}") for s in range(self.num_scales)])
        self.upsample = keras.layers.UpSampling2D(2, interpolation="nearest", name="disp_up")

    def _disparity(self, s: int, features):
        return self.max_disparity * keras.ops.sigmoid(self.heads[s](features))

    def call(self, latent, skips):
        n = len(self.widths)
        disps: dict[int, Any] = {}
        y = latent                                             # at scale n
        for j, i in enumerate(range(n, 0, -1)):                # block i makes scale i-1
            t = self.reduce[j](y)
            coarser = disps.get(i)                             # disparity at scale i, if any
            if i > 1:
                u = self.unpools[j](t, skips[i - 2])
                if coarser is not None:
                    u = keras.ops.concatenate(
                        [u, keras.ops.cast(self.upsample(coarser), u.dtype)], axis=-1)
            else:
                u = t
                if coarser is not None:   # enters the stride-2 layer at its input size
                    u = keras.ops.concatenate([u, keras.ops.cast(coarser, u.dtype)], axis=-1)
            y = self.expand[j](u)                              # at scale i-1
            if i - 1 < self.num_scales:
                disps[i - 1] = self._disparity(i - 1, y)
        return [disps[s] for s in range(self.num_scales)]


def _decoder_out_widths(widths) -> tuple[int, ...]:
    """Output width of decoder block i (index i-1): C_{i-1}, and C_1 // 2 at full resolution."""
    return (max(4, widths[0] // 2),) + tuple(widths[:-1])


class PoseCNN(keras.layers.Layer):
    """SfMLearner-style pose encoder of the ``separate`` architecture.

    ``call(pairs [N, H, W, 6])`` (t and t' stacked on channels) -> ``[N, C_last]``: stride-2
    convs with ReLU, then the global average over space.
    """

    def __init__(self, widths, kernels, seeds: _Seeds, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        self.convs = _keep(self, [
            keras.layers.Conv2D(c, k, strides=2, padding="same", activation="relu",
                                kernel_initializer=_he(seeds), name=f"conv{i}")
            for i, (c, k) in enumerate(zip(self.widths, self.kernels), start=1)])

    def call(self, pairs):
        x = pairs
        for conv in self.convs:
            x = conv(x)
        return keras.ops.mean(x, axis=(1, 2))


class FCGroup(keras.layers.Layer):
    """One of the three decoupled fully connected groups: ``[N, D] -> [N, n]`` raw outputs.

    Hidden layers ``units`` with ReLU; the linear output layer runs in float32 and starts
    tiny (``out_std`` times a unit-variance init) so that the initial prediction is its bias:
    near-zero motion, or the randomly drawn initial intrinsics. Tiny, not zero, so that the
    hidden layers get a gradient from the first step.
    """

    def __init__(self, units, outputs: int, out_std: float, bias, seeds: _Seeds, **kwargs):
        super().__init__(**kwargs)
        self.hidden = _keep(self, [
            keras.layers.Dense(u, activation="relu", kernel_initializer=_he(seeds), name=f"fc{i}")
            for i, u in enumerate(units, start=1)])
        self.out = keras.layers.Dense(
            outputs, dtype="float32", name="out",
            kernel_initializer=keras.initializers.VarianceScaling(
                scale=out_std ** 2, mode="fan_in", distribution="truncated_normal",
                seed=seeds()),
            bias_initializer=keras.initializers.Constant(
                np.zeros(outputs, np.float32) if bias is None else np.asarray(bias, np.float32)))

    def call(self, features):
        x = features
        for layer in self.hidden:
            x = layer(x)
        return self.out(x)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@keras.saving.register_keras_serializable(package="st_monodepth")
class STMonoDepth(keras.Model):
    """Depth, egomotion and intrinsics from monocular frames (contract: docs/design.md).

    ``model(left [B, F, H, W, 3], training=...)`` -> dict:

    * ``disp``: ``num_scales`` tensors ``[B, F, H/2^s, W/2^s, 2]`` float32, channel 0 ``D^l``,
      1 ``D^r``, fractions of the width in ``(0, max_disparity)``.
    * ``rotation`` ``[B, S, 3]`` (axis-angle, rad), ``translation`` ``[B, S, 3]`` (m) of
      ``T_src_to_t`` and ``intrinsics`` ``[B, S, 4]`` (fx, fy, x0, y0 in pixels of the input
      size), float32, for the S = F - 1 pairs (frame 0, frame s).

    The encoder and decoder run once on all B*F frames; ``depth`` and ``motion`` are the
    sub-networks used by export. H and W must be divisible by ``2**num_blocks``; the model is
    built for ``(height, width)`` but runs at any such size (intrinsics follow the input size).
    """

    def __init__(self, cfg: ModelConfig, height: int, width: int, seed: int | None = 0,
                 **kwargs):
        super().__init__(**kwargs)
        _validate(cfg, height, width)
        self.cfg = dataclasses.replace(cfg)
        self.height, self.width, self.seed = int(height), int(width), seed
        self.arch = cfg.arch
        seeds = _Seeds(seed)
        n = cfg.num_blocks
        widths = scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)
        kernels = tuple(cfg.encoder_kernels[:n])
        self.encoder = DepthEncoder(widths, kernels, seeds, name="encoder")
        self.decoder = DepthDecoder(widths, kernels, cfg.num_scales, cfg.max_disparity, seeds,
                                    init_disparity=cfg.init_disparity, name="decoder")
        self.pose_cnn = None
        if cfg.arch == "separate":
            self.pose_cnn = PoseCNN(cfg.pose_cnn_widths, cfg.pose_cnn_kernels, seeds,
                                    name="pose_cnn")
        if cfg.motion_features not in ("flatten", "gap"):
            raise ValueError(f"model.motion_features must be 'flatten' or 'gap', got "
                             f"{cfg.motion_features!r}")
        self.motion_reduce = None
        if cfg.arch == "combined" and cfg.motion_code_channels > 0:
            self.motion_reduce = keras.layers.Conv2D(
                cfg.motion_code_channels, 1, activation="relu", kernel_initializer=_he(seeds),
                name="motion_code")
        self.init_intrinsics = _draw_initial_intrinsics(cfg, seed)   # fractions of W, H
        fx, fy, x0, y0 = self.init_intrinsics
        intr_bias = [*_softplus_inverse([fx, fy]), x0 - 0.5, y0 - 0.5]
        # The pose outputs start at ~1e-2 of a unit-variance layer, i.e. ~1e-4 rad and 1e-3 m
        # with the default scales; the intrinsics at ~1e-3 around the drawn values.
        self.translation_head = FCGroup(cfg.fc_units, 3, 1e-2, None, seeds, name="translation")
        self.rotation_head = FCGroup(cfg.fc_units, 3, 1e-2, None, seeds, name="rotation")
        self.intrinsics_head = FCGroup(cfg.fc_units, 4, 1e-3, intr_bias, seeds,
                                       name="intrinsics")

    # -- sub-networks ----------------------------------------------------------------------
    def depth(self, images, training=None):
        """``images [N, H, W, 3]`` -> list of ``num_scales`` disparities ``[N, H/2^s, W/2^s, 2]``."""
        self._check_images(images)
        latent, skips = self.encoder(images, with_indices=True, training=training)
        return self.decoder(latent, skips, training=training)

    def motion(self, image_t, image_src, training=None):
        """``image_t``, ``image_src`` ``[N, H, W, 3]`` -> dict ``rotation`` ``[N, 3]``,
        ``translation`` ``[N, 3]``, ``intrinsics`` ``[N, 4]`` (pixels of the input size) of
        ``T_src_to_t``."""
        self._check_images(image_t)
        self._check_images(image_src)
        height, width = _dim(image_t, 1), _dim(image_t, 2)
        if self.pose_cnn is None:
            n = tf.shape(image_t)[0]
            latent, _ = self.encoder(keras.ops.concatenate([image_t, image_src], axis=0),
                                     with_indices=False, training=training)
            code = self._motion_code(latent, training)
            features = keras.ops.concatenate([code[:n], code[n:]], axis=-1)
        else:
            pairs = keras.ops.concatenate([image_t, image_src], axis=-1)
            features = self.pose_cnn(pairs, training=training)
        return self._heads(features, height, width, training)

    def call(self, left, training=None, src_offsets=None):
        """``src_offsets`` (the data's frame offsets of the sources, e.g. ``(-1, 1)``): pairs
        with a later source are fed to the motion heads in temporal order, (t', t), and the
        predicted ``T_t_to_src`` is inverted. The heads then always predict motion forward
        in time, so a constant-velocity bias is learnable; fed in the given order, the t-1 and
        t+1 motions have opposite signs and the head's initial best guess is no motion."""
        if len(left.shape) != 5:
            raise ValueError(f"model input must be [B, F, H, W, 3], got shape {left.shape}")
        if left.shape[1] is not None and left.shape[1] < 2:
            raise ValueError(f"model input needs F >= 2 frames (target + sources), "
                             f"got F={left.shape[1]}")
        b, f = tf.shape(left)[0], _dim(left, 1)
        height, width = _dim(left, 2), _dim(left, 3)
        s = f - 1
        frames = tf.reshape(left, [-1, height, width, 3])                  # [B*F, H, W, 3]
        self._check_images(frames)
        latent, skips = self.encoder(frames, with_indices=True, training=training)
        disps = self.decoder(latent, skips, training=training)
        disp = [tf.reshape(d, [b, f, _dim(d, 1), _dim(d, 2), 2]) for d in disps]

        later = [bool(o > 0) for o in src_offsets] if src_offsets is not None else [False] * s
        if len(later) != s:
            raise ValueError(f"{len(later)} src_offsets for {s} source frames")
        swap = tf.reshape(tf.constant(later), [1, s, 1])

        def ordered(x):
            """[B, F, ...] per-frame values -> (current, previous) per pair, [B, S, ...]."""
            target = tf.repeat(x[:, :1], s, axis=1)
            src = x[:, 1:]
            sw = tf.reshape(swap, [1, s] + [1] * (len(x.shape) - 2))
            return tf.where(sw, src, target), tf.where(sw, target, src)

        if self.pose_cnn is None:
            code = self._motion_code(latent, training)                    # [B*F, D]
            cur, prev = ordered(tf.reshape(code, [b, f, code.shape[-1]]))
            features = tf.reshape(keras.ops.concatenate([cur, prev], axis=-1),
                                  [-1, 2 * code.shape[-1]])                # [B*S, 2D]
        else:
            cur, prev = ordered(left)
            pairs = keras.ops.concatenate([cur, prev], axis=-1)            # [B, S, H, W, 6]
            features = self.pose_cnn(tf.reshape(pairs, [-1, height, width, 6]),
                                     training=training)
        out = self._heads(features, height, width, training)
        out = {k: tf.reshape(v, [b, s, v.shape[-1]]) for k, v in out.items()}
        if any(later):
            # The heads predicted T_t_to_src for these pairs: invert (R, t) -> (R^T, -R^T t).
            rot, trans = out["rotation"], out["translation"]
            rot_t = tf.linalg.matrix_transpose(_rotation_matrix(rot))
            inv_trans = -tf.linalg.matvec(rot_t, trans)
            sw = tf.broadcast_to(swap, tf.shape(rot))
            out["rotation"] = tf.where(sw, -rot, rot)
            out["translation"] = tf.where(sw, inv_trans, trans)
        out["disp"] = disp
        return out

    def _motion_code(self, latent, training):
        """``[N, h, w, C]`` bottleneck -> ``[N, D]`` per-frame code for the FC groups."""
        if self.motion_reduce is not None:
            latent = self.motion_reduce(latent, training=training)
        if self.cfg.motion_features == "gap":
            return keras.ops.mean(latent, axis=(1, 2))
        shape = latent.shape
        if shape[1] is None or shape[2] is None:
            raise ValueError("motion_features='flatten' needs static input sizes")
        if (shape[1], shape[2]) != self._bottleneck_hw:
            raise ValueError(f"the FC groups read a flattened {self._bottleneck_hw} bottleneck "
                             f"(input {self.height}x{self.width}); got a {shape[1:3]} one: resize "
                             "inputs to the training size (the exported model does)")
        return keras.ops.reshape(latent, [-1, shape[1] * shape[2] * shape[3]])

    @property
    def _bottleneck_hw(self):
        f = 2 ** self.cfg.num_blocks
        return (self.height // f, self.width // f)

    def _heads(self, features, height, width, training):
        rot = self.rotation_head(features, training=training) * self.cfg.rotation_scale
        trans = self.translation_head(features, training=training) * self.cfg.translation_scale
        raw = self.intrinsics_head(features, training=training)           # float32 [N, 4]
        size = keras.ops.cast(keras.ops.stack([width, height]), "float32")
        focal = keras.ops.softplus(raw[:, :2]) * size    # positive focal lengths
        centre = (0.5 + raw[:, 2:]) * size               # linear: a softplus would bias it
        return {"rotation": rot, "translation": trans,
                "intrinsics": keras.ops.concatenate([focal, centre], axis=-1)}

    def _check_images(self, images):
        if len(images.shape) != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must be [N, H, W, 3], got shape {images.shape}")
        n = self.cfg.num_blocks
        factor = 2 ** n
        bad = [f"{name} {size}" for name, size in (("height", images.shape[1]),
                                                    ("width", images.shape[2]))
               if size is not None and size % factor != 0]
        if bad:
            raise ValueError(f"input {' and '.join(bad)} not divisible by 2**num_blocks = "
                             f"2**{n} = {factor}")

    # -- bookkeeping -----------------------------------------------------------------------
    def parameter_groups(self) -> dict[str, list]:
        """Trainable variables per group (the trainer's per-group learning-rate multipliers).
        The disparity prediction layers belong to the decoder."""
        groups = {"encoder": list(self.encoder.trainable_variables),
                  "decoder": list(self.decoder.trainable_variables),
                  "translation": list(self.translation_head.trainable_variables),
                  "rotation": list(self.rotation_head.trainable_variables),
                  "intrinsics": list(self.intrinsics_head.trainable_variables)}
        if self.motion_reduce is not None:   # shared by the three FC groups: its own group
            groups["motion_code"] = list(self.motion_reduce.trainable_variables)
        if self.pose_cnn is not None:
            groups["pose_cnn"] = list(self.pose_cnn.trainable_variables)
        return groups

    def get_config(self):
        cfg = {k: list(v) if isinstance(v, tuple) else v
               for k, v in dataclasses.asdict(self.cfg).items()}
        return {"cfg": cfg, "height": self.height, "width": self.width, "seed": self.seed,
                "name": self.name}

    @classmethod
    def from_config(cls, config):
        config = dict(config)
        cfg = ModelConfig(**{k: tuple(v) if isinstance(v, list) else v
                             for k, v in config.pop("cfg").items()})
        model = cls(cfg, **config)
        model.build_variables()
        return model

    def build_variables(self) -> None:
        """Create every variable with one forward pass of 1 sample x 2 frames. With global
        pooling no weight depends on the input size and the smallest valid size (2^n x 2^n) is
        enough; a flattened bottleneck fixes the FC input width, so the working size is used."""
        if self.cfg.motion_features == "flatten" and self.pose_cnn is None:
            h, w = self.height, self.width
        else:
            h = w = 2 ** self.cfg.num_blocks
        self(tf.zeros([1, 2, h, w, 3]), training=False)


def _draw_initial_intrinsics(cfg: ModelConfig, seed: int | None) -> tuple[float, ...]:
    """The paper initialises the intrinsics randomly: fx/W, fy/H, x0/W, y0/H uniform in the
    configured ranges, from a generator seeded by ``seed`` (train.seed)."""
    rng = np.random.default_rng(seed)
    return tuple(float(rng.uniform(lo, hi)) for lo, hi in
                 (cfg.init_fx_range, cfg.init_fy_range, cfg.init_x0_range, cfg.init_y0_range))


def build_model(cfg: ModelConfig, height: int, width: int, seed: int | None = 0) -> STMonoDepth:
    """Build (and create the variables of) the network for ``height x width`` inputs.

    ``seed`` fixes every initialiser and the random initial intrinsics (pass train.seed).
    Raises ``ValueError`` if H or W is not divisible by ``2**cfg.num_blocks``.
    """
    _validate(cfg, height, width)
    model = STMonoDepth(cfg, height, width, seed=seed, name=f"st_monodepth_{cfg.arch}")
    model.build_variables()
    return model


# --------------------------------------------------------------------------------------------
# Accounting
# --------------------------------------------------------------------------------------------
def count_parameters(model: STMonoDepth) -> dict[str, int]:
    """Trainable parameters: ``total``, ``encoder``, ``decoder`` (with the disparity layers),
    ``heads`` (the three FC groups *and* the combined arch's ``motion_code`` 1x1 conv, which
    only they read), ``motion_code`` (that conv alone, already in ``heads``; 0 without it) and
    ``pose_cnn`` (0 for ``combined``). ``total = encoder + decoder + heads + pose_cnn``.

    The heads of a ``combined`` model with ``motion_features="flatten"`` depend on the size
    the model was built for (their input is the flattened ``h_N x w_N`` bottleneck)."""
    size = lambda vs: int(sum(int(np.prod(v.shape)) for v in vs))
    groups = model.parameter_groups()
    code = size(groups.get("motion_code", []))
    counts = {"encoder": size(groups["encoder"]), "decoder": size(groups["decoder"]),
              "heads": sum(size(groups[h]) for h in _HEADS) + code, "motion_code": code,
              "pose_cnn": size(groups.get("pose_cnn", []))}
    counts["total"] = size(model.trainable_variables)
    assert counts["total"] == counts["encoder"] + counts["decoder"] + counts["heads"] \
        + counts["pose_cnn"], "a trainable variable belongs to no parameter group"
    return {"total": counts["total"], **{k: counts[k] for k in
                                          ("encoder", "decoder", "heads", "motion_code",
                                           "pose_cnn")}}


@dataclass(frozen=True)
class LayerSpec:
    """One weight layer of the plan, for analytic parameter and FLOP counts.

    ``kind`` is ``conv`` (output ``out_hw``), ``deconv`` (transposed; ``in_hw`` is its input
    grid) or ``dense``. FLOPs are 2 per multiply-add plus 1 per bias add, as tf.profiler
    counts Conv2D / Conv2DBackpropInput / MatMul / BiasAdd."""
    part: str
    name: str
    kind: str
    kernel: int
    cin: int
    cout: int
    in_hw: tuple[int, int]
    out_hw: tuple[int, int]

    @property
    def params(self) -> int:
        return self.kernel * self.kernel * self.cin * self.cout + self.cout

    @property
    def flops(self) -> int:
        taps = self.kernel * self.kernel * self.cin * self.cout
        grid = self.in_hw if self.kind == "deconv" else self.out_hw
        return 2 * taps * grid[0] * grid[1] + self.cout * self.out_hw[0] * self.out_hw[1]


def architecture_plan(cfg: ModelConfig, height: int, width: int) -> list[LayerSpec]:
    """Every weight layer with its shapes, for one image (depth) and one pair (motion).

    Mirrors ``STMonoDepth``'s construction; tests check it against the built model's
    parameter count and against tf.profiler's FLOP count. Parts: ``encoder``, ``decoder``,
    ``pose_cnn`` (separate), ``motion_code`` (combined with ``motion_code_channels > 0``: the
    1x1 conv on one frame's bottleneck) and the three FC groups, whose first layer reads
    ``motion_feature_width(cfg, height, width)`` features."""
    _validate(cfg, height, width)
    _validate_motion(cfg)
    n = cfg.num_blocks
    widths = scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)
    kernels = cfg.encoder_kernels[:n]
    hw = [(height // 2 ** i, width // 2 ** i) for i in range(n + 1)]
    plan = []
    cin = 3
    for i in range(1, n + 1):
        c, k = widths[i - 1], kernels[i - 1]
        plan.append(LayerSpec("encoder", f"block{i}_conv_s2", "conv", k, cin, c, hw[i - 1], hw[i]))
        plan.append(LayerSpec("encoder", f"block{i}_conv_s1", "conv", k, c, c, hw[i], hw[i]))
        cin = c
    outs = _decoder_out_widths(widths)
    cin = widths[-1]
    for i in range(n, 0, -1):
        c, k = outs[i - 1], kernels[i - 1]
        plan.append(LayerSpec("decoder", f"block{i}_deconv_s1", "deconv", k, cin, c, hw[i], hw[i]))
        extra = 2 if i < cfg.num_scales else 0        # the coarser disparity passed up
        if i > 1:
            plan.append(LayerSpec("decoder", f"block{i}_unpool_deconv", "deconv", k, c + extra,
                                  c, hw[i - 1], hw[i - 1]))
        else:
            plan.append(LayerSpec("decoder", f"block{i}_deconv_s2", "deconv", k, c + extra, c,
                                  hw[i], hw[i - 1]))
        if i - 1 < cfg.num_scales:
            plan.append(LayerSpec("decoder", f"disp{i - 1}", "conv", _DISP_KERNEL, c, 2,
                                  hw[i - 1], hw[i - 1]))
        cin = c
    if cfg.arch == "separate":
        cin, size = 6, (height, width)
        for j, (c, k) in enumerate(zip(cfg.pose_cnn_widths, cfg.pose_cnn_kernels), start=1):
            out = (math.ceil(size[0] / 2), math.ceil(size[1] / 2))
            plan.append(LayerSpec("pose_cnn", f"conv{j}", "conv", k, cin, c, size, out))
            cin, size = c, out
    elif cfg.motion_code_channels > 0:
        plan.append(LayerSpec("motion_code", "motion_code", "conv", 1, widths[-1],
                              cfg.motion_code_channels, hw[n], hw[n]))
    features = motion_feature_width(cfg, height, width)
    for head in _HEADS:
        d = features
        for j, u in enumerate(cfg.fc_units, start=1):
            plan.append(LayerSpec(head, f"fc{j}", "dense", 1, d, u, (1, 1), (1, 1)))
            d = u
        plan.append(LayerSpec(head, "out", "dense", 1, d, _HEAD_SIZES[head], (1, 1), (1, 1)))
    return plan


def motion_feature_width(cfg: ModelConfig, height: int, width: int) -> int:
    """Input width of the first layer of each FC group.

    ``combined``: the two frames' codes concatenated, ``2 * h_N * w_N * C'`` for
    ``motion_features="flatten"`` and ``2 * C'`` for ``"gap"``, with ``h_N x w_N`` the
    bottleneck grid (``H / 2^N x W / 2^N``) and ``C' = motion_code_channels`` or ``C_N`` when
    that is 0. ``separate``: the pose CNN's last width (it is spatially averaged; neither
    motion option applies)."""
    _validate(cfg, height, width)
    _validate_motion(cfg)
    if cfg.arch == "separate":
        return int(cfg.pose_cnn_widths[-1])
    n = cfg.num_blocks
    channels = cfg.motion_code_channels or \
        scaled_widths(cfg.encoder_widths, cfg.width_multiplier, n)[-1]
    grid = (height // 2 ** n) * (width // 2 ** n) if cfg.motion_features == "flatten" else 1
    return 2 * grid * channels


def _validate_motion(cfg: ModelConfig) -> None:
    if cfg.motion_features not in MOTION_FEATURES:
        raise ValueError(f"model.motion_features must be one of {MOTION_FEATURES}, got "
                         f"{cfg.motion_features!r}")
    if int(cfg.motion_code_channels) < 0:
        raise ValueError(f"model.motion_code_channels must be >= 0 (0 = keep the bottleneck's "
                         f"channels), got {cfg.motion_code_channels}")


def flops_breakdown(cfg: ModelConfig, height: int, width: int) -> dict[str, float]:
    """Forward GFLOPs (multiply-adds x 2 + bias adds; activations, pooling and unpooling are
    memory-bound and left out, about 1 %): ``encoder`` and ``decoder`` per image,
    ``pose_cnn`` and ``heads`` per (t, t') pair, ``depth_per_image`` = encoder + decoder and
    ``motion_per_pair`` = what a pair adds to ``call()`` on top of its frames' depth passes
    (heads, plus the pose CNN for ``separate``; ``motion()`` alone also re-runs the encoder
    on both frames for ``combined``).

    ``heads`` includes ``motion_code``, the combined arch's 1x1 conv counted on both frames
    of the pair as ``motion()`` runs it (``call()`` runs it once per frame, F times for
    F - 1 pairs, so this slightly over-counts there: < 0.01 % of a sample)."""
    parts = {"encoder": 0, "decoder": 0, "pose_cnn": 0, "heads": 0, "motion_code": 0}
    for spec in architecture_plan(cfg, height, width):
        if spec.part == "motion_code":
            parts["motion_code"] += 2 * spec.flops          # t and t'
            parts["heads"] += 2 * spec.flops
        else:
            parts["heads" if spec.part in _HEADS else spec.part] += spec.flops
    g = {k: v / 1e9 for k, v in parts.items()}
    g["depth_per_image"] = g["encoder"] + g["decoder"]
    g["motion_per_pair"] = g["pose_cnn"] + g["heads"]
    return g


def forward_gflops(cfg: ModelConfig, height: int, width: int) -> float:
    """Forward GFLOPs of the depth network (encoder + decoder) for one image."""
    return flops_breakdown(cfg, height, width)["depth_per_image"]


def profiled_flops(model: STMonoDepth, height: int, width: int) -> dict[str, int]:
    """FLOPs of ``model.depth`` on one ``height x width`` image, per op type, as tf.profiler
    counts them on the traced graph (the independent check of ``flops_breakdown``)."""
    fn = tf.function(lambda images: model.depth(images), jit_compile=False)
    graph = fn.get_concrete_function(tf.TensorSpec([1, height, width, 3], tf.float32)).graph
    opts = tf.compat.v1.profiler.ProfileOptionBuilder.float_operation()
    opts["output"] = "none"
    logger = tf.get_logger()
    level = logger.level
    logger.setLevel("ERROR")   # the v1 profiler's own deprecation warnings are noise here
    try:
        report = tf.compat.v1.profiler.profile(graph=graph, cmd="op", options=opts)
    finally:
        logger.setLevel(level)
    counts: dict[str, int] = {}

    def walk(node):
        for child in node.children:
            counts[child.name] = counts.get(child.name, 0) + int(child.float_ops)
            walk(child)
    walk(report)
    return counts
