"""The subclassed network as it was before the functional rewrite (commit 0cf9be2), frozen as
the reference that tests/test_functional.py compares the functional models against.

Only what the comparison needs is kept (construction, ``call``, ``depth``, ``motion``,
``parameter_groups``); the accounting, validation messages and config round trip live in
st_monodepth and are tested there. Do not "fix" this file: its value is that it is the old
code. It is not registered as a Keras serializable, so it cannot shadow the real class.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import keras
import numpy as np
import tensorflow as tf

from st_monodepth.config import ModelConfig, scaled_widths
from st_monodepth.geometry import rotation_matrix as _rotation_matrix
from st_monodepth.layers import MaskedUnpool, MaxPoolMask

_DISP_KERNEL = 3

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
class LegacySTMonoDepth(keras.Model):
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




def build_legacy_model(cfg: ModelConfig, height: int, width: int,
                       seed: int | None = 0) -> LegacySTMonoDepth:
    """The old ``build_model`` (without its validation): construct, then one build pass."""
    model = LegacySTMonoDepth(cfg, height, width, seed=seed, name=f"st_monodepth_{cfg.arch}")
    model.build_variables()
    return model
