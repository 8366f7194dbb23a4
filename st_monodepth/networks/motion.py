"""The motion side: the separate arch's pose CNN, the three FC groups, pixel intrinsics, and
the K that can replace the intrinsics group (calibrated, or learned per sequence).

* ``combined``: the FC groups read the codes of the target t and a source t' from the depth
  encoder's bottleneck (flattened or globally averaged, optionally through a shared 1x1
  conv), concatenated; the wiring lives with the model (st_monodepth/model.py).
* ``separate``: a 7-layer SfMLearner-style CNN on the channel-stacked pair (t, t'), spatially
  averaged, feeds the same FC groups.
"""
from __future__ import annotations

import keras
import numpy as np
import tensorflow as tf

from ..layers import SmallMapConv2D
from .common import LayerGroup, Seeds, he, keep

HEADS = ("translation", "rotation", "intrinsics")
HEAD_SIZES = {"translation": 3, "rotation": 3, "intrinsics": 4}


def fc_heads(cfg) -> tuple[str, ...]:
    """The FC groups a ``ModelConfig`` runs: the intrinsics one only when it predicts K
    (``intrinsics=learned`` with ``intrinsics_head=fc``); otherwise it is built, for the seeds,
    but never called, so it has no weights."""
    predicts_k = cfg.intrinsics == "learned" and cfg.intrinsics_head == "fc"
    return HEADS if predicts_k else tuple(h for h in HEADS if h != "intrinsics")


class PoseCNN(LayerGroup):
    """SfMLearner-style pose encoder of the ``separate`` architecture.

    ``features(image_t, image_src)`` (each ``[N, H, W, 3]``) -> ``[N, C_last]``: the pair
    stacked on channels, stride-2 convs with ReLU, then the global average over space.
    """

    def __init__(self, widths, kernels, seeds: Seeds, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        self.convs = keep(self, [
            SmallMapConv2D(c, k, strides=2, padding="same", activation="relu",
                           kernel_initializer=he(seeds), name=f"conv{i}")
            for i, (c, k) in enumerate(zip(self.widths, self.kernels), start=1)])
        self.stack = keras.layers.Concatenate(name="pose_pair")
        self.pool = keras.layers.GlobalAveragePooling2D(name="pose_gap")

    def features(self, image_t, image_src, training=None):
        x = self.stack([image_t, image_src])
        for conv in self.convs:
            x = conv(x, training=training)
        return self.pool(x)


class FCGroup(LayerGroup):
    """One of the three decoupled fully connected groups: ``[N, D] -> [N, n]``.

    Hidden layers ``units`` with ``activation`` (ReLU or leaky ReLU, slope 0.2); the linear
    output layer runs in float32 and starts tiny (``out_std`` times a unit-variance init) so
    that the initial prediction is its bias: near-zero motion, or the randomly drawn initial
    intrinsics. Tiny, not zero, so that the hidden layers get a gradient from the first
    step. ``scale`` (if given) multiplies the output (the pose groups' metres / radians per
    unit). Layer names carry the group's name (unique in a functional model); the attributes
    stay ``fc1..``, ``out`` (checkpoint keys).
    """

    def __init__(self, units, outputs: int, out_std: float, bias, seeds: Seeds,
                 scale: float | None = None, activation: str = "relu", **kwargs):
        super().__init__(**kwargs)
        name = self.name
        self.hidden = keep(self, [
            keras.layers.Dense(u, activation=activation, kernel_initializer=he(seeds),
                               name=f"{name}_fc{i}")
            for i, u in enumerate(units, start=1)],
            attrs=[f"fc{i}" for i in range(1, len(units) + 1)])
        self.out = keras.layers.Dense(
            outputs, dtype="float32", name=f"{name}_out",
            kernel_initializer=keras.initializers.VarianceScaling(
                scale=out_std ** 2, mode="fan_in", distribution="truncated_normal",
                seed=seeds()),
            bias_initializer=keras.initializers.Constant(
                np.zeros(outputs, np.float32) if bias is None else np.asarray(bias, np.float32)))
        self.scale = None if scale is None else \
            keras.layers.Rescaling(float(scale), dtype="float32", name=name)

    def predict(self, features, training=None):
        x = features
        for layer in self.hidden:
            x = layer(x, training=training)
        x = self.out(x, training=training)
        return x if self.scale is None else self.scale(x)


def code_norm(name: str = "code_norm") -> keras.layers.Layer:
    """Layer normalisation over a code's features, without learned scale or shift.

    The epsilon is tiny because the codes themselves can be (a bottleneck of ~1e-3 was
    measured); Keras' default 1e-3 would leave such a code unnormalised."""
    return keras.layers.LayerNormalization(axis=-1, epsilon=1e-10, center=False, scale=False,
                                           dtype="float32", name=name)


@keras.saving.register_keras_serializable(package="st_monodepth")
class NormalizedDifference(keras.layers.Layer):
    """``[code_a [N, D], code_b [N, D]]`` -> ``[N, 3D]``: ``code_a``, ``code_b`` and the
    layer-normalised ``code_a - code_b`` (``model.motion_pair: normalized_difference``; the
    codes are expected normalised already, by :func:`code_norm`), float32.

    float32 whatever the policy: the point of the layer is a difference of nearly equal
    codes, which bfloat16's 8-bit mantissa would round away (and under mixed_bfloat16 the
    codes would come in as bfloat16 beside the float32 norm, which tf.concat refuses)."""

    def __init__(self, **kwargs):
        kwargs.setdefault("dtype", "float32")
        super().__init__(**kwargs)
        self.norm = code_norm("difference_norm")

    def call(self, codes):
        a, b = codes
        return tf.concat([a, b, self.norm(a - b)], axis=-1)


@keras.saving.register_keras_serializable(package="st_monodepth")
class PixelIntrinsics(keras.layers.Layer):
    """The intrinsics group's raw output -> ``(fx, fy, x0, y0)`` in pixels of an image.

    ``call(raw [N, 4], image [M, H, W, C])`` -> ``[N, 4]`` float32 with ``fx = softplus(raw_0)
    W``, ``fy = softplus(raw_1) H`` (positive focal lengths) and ``x0 = (0.5 + raw_2) W``,
    ``y0 = (0.5 + raw_3) H`` (linear: a softplus would bias the principal point). Only the
    image's spatial size is read (M need not be N), so the intrinsics follow the input size,
    also when it is only known when the graph runs.
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("dtype", "float32")
        super().__init__(**kwargs)

    def compute_output_spec(self, raw, image):
        return keras.KerasTensor((raw.shape[0], 4), dtype="float32")

    def call(self, raw, image):
        return raw_to_pixels(raw, image_size(image))


def image_size(image) -> tf.Tensor:
    """float32 ``[2]`` = (W, H) of an ``[M, H, W, C]`` image, static or known at run time."""
    shape = tf.shape(image)
    return tf.cast(tf.stack([shape[2], shape[1]]), tf.float32)


def raw_to_pixels(raw, size) -> tf.Tensor:
    """``raw [N, 4]`` -> ``(fx, fy, x0, y0)`` ``[N, 4]`` float32 in pixels of an image of
    ``size`` = (W, H): the one parametrisation of every learned K (:class:`PixelIntrinsics`,
    :class:`SequenceIntrinsics`)."""
    raw = tf.cast(raw, tf.float32)
    focal = tf.math.softplus(raw[:, :2]) * size
    centre = (0.5 + raw[:, 2:]) * size
    return tf.concat([focal, centre], axis=-1)


@keras.saving.register_keras_serializable(package="st_monodepth")
class SequenceIntrinsics(keras.layers.Layer):
    """``model.intrinsics_head=per_sequence``: one learnable K per calibration (Fang et al.,
    ICRA 2022) instead of the intrinsics FC group.

    The weight ``raw`` ``[C, 4]`` holds (a, b, c, d) of each of the C calibrations, mapped to
    pixels exactly as :class:`PixelIntrinsics` maps the FC group's output; every row starts at
    ``initial_raw`` (the FC group's output bias), so both heads start from the same K.

    ``call(features [N, D], image [M, H, W, C], calibration_index=None)`` -> ``[N, 4]``
    float32 (fx, fy, x0, y0) in pixels of the image: row ``calibration_index[n]`` (int
    ``[N]``) for each sample. An index outside ``[0, C)`` (the pipeline writes -1 for a date
    not in the list) or no index at all gives the **default**, the mean of the C learned K
    in pixels (the only one when C = 1). ``features`` only gives N; the K of a calibration
    does not depend on the images.
    """

    def __init__(self, num_calibrations: int, initial_raw, **kwargs):
        kwargs.setdefault("dtype", "float32")
        super().__init__(**kwargs)
        self.num_calibrations = int(num_calibrations)
        if self.num_calibrations < 1:
            raise ValueError(f"per-sequence intrinsics need at least one calibration, got "
                             f"{num_calibrations}")
        self.initial_raw = [float(v) for v in np.ravel(initial_raw)]
        if len(self.initial_raw) != 4:
            raise ValueError(f"initial_raw must hold (a, b, c, d), got {self.initial_raw}")
        self.raw = self.add_weight(
            shape=(self.num_calibrations, 4), name="raw", trainable=True,
            initializer=keras.initializers.Constant(
                np.tile(np.asarray(self.initial_raw, np.float32), (self.num_calibrations, 1))))
        self.built = True

    def table(self, size) -> tf.Tensor:
        """``[C + 1, 4]`` pixels of an image of ``size`` = (W, H): the C calibrations' K, then
        the default (their mean)."""
        k = raw_to_pixels(self.raw, size)
        return tf.concat([k, tf.reduce_mean(k, axis=0, keepdims=True)], axis=0)

    def compute_output_spec(self, features, image, calibration_index=None):
        return keras.KerasTensor((features.shape[0], 4), dtype="float32")

    def call(self, features, image, calibration_index=None):
        rows = self.table(image_size(image))
        default = self.num_calibrations                     # the row of the mean
        if calibration_index is None:
            index = tf.fill([tf.shape(features)[0]], default)
        else:
            index = tf.cast(tf.reshape(calibration_index, [-1]), tf.int32)
            index = tf.where((index >= 0) & (index < default), index, default)
        return tf.gather(rows, index)

    def get_config(self):
        return {**super().get_config(), "num_calibrations": self.num_calibrations,
                "initial_raw": list(self.initial_raw)}


@keras.saving.register_keras_serializable(package="st_monodepth")
class CalibratedIntrinsics(keras.layers.Layer):
    """``model.intrinsics=calibrated``: the calibration instead of the intrinsics group.

    ``call(features [N, D], image [M, H, W, C])`` -> ``[N, 4]`` float32 ``(fx, fy, x0, y0)``
    in pixels of the image, from ``fractions`` = ``(fx/W, fy/H, x0/W, y0/H)`` of the rig's
    calibration, so it follows the input size exactly as :class:`PixelIntrinsics` does.
    """

    def __init__(self, fractions, **kwargs):
        kwargs.setdefault("dtype", "float32")
        super().__init__(**kwargs)
        self.fractions = tuple(float(v) for v in fractions)
        if len(self.fractions) != 4 or min(self.fractions[:2]) <= 0:
            raise ValueError(f"calibration fractions must be (fx/W, fy/H, x0/W, y0/H) with "
                             f"positive focal lengths, got {self.fractions}")

    def compute_output_spec(self, features, image):
        return keras.KerasTensor((features.shape[0], 4), dtype="float32")

    def call(self, features, image):
        shape = tf.shape(image)
        size = tf.cast(tf.stack([shape[2], shape[1], shape[2], shape[1]]), tf.float32)
        k = tf.constant(self.fractions, tf.float32) * size
        return tf.tile(k[None], [tf.shape(features)[0], 1])

    def get_config(self):
        return {**super().get_config(), "fractions": list(self.fractions)}
