"""The motion side: the separate arch's pose CNN, the three FC groups, pixel intrinsics.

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

from .common import LayerGroup, Seeds, he, keep

HEADS = ("translation", "rotation", "intrinsics")
HEAD_SIZES = {"translation": 3, "rotation": 3, "intrinsics": 4}


class PoseCNN(LayerGroup):
    """SfMLearner-style pose encoder of the ``separate`` architecture.

    ``features(image_t, image_src)`` (each ``[N, H, W, 3]``) -> ``[N, C_last]``: the pair
    stacked on channels, stride-2 convs with ReLU, then the global average over space.
    """

    def __init__(self, widths, kernels, seeds: Seeds, **kwargs):
        super().__init__(**kwargs)
        self.widths, self.kernels = tuple(widths), tuple(kernels)
        self.convs = keep(self, [
            keras.layers.Conv2D(c, k, strides=2, padding="same", activation="relu",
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

    Hidden layers ``units`` with ReLU; the linear output layer runs in float32 and starts
    tiny (``out_std`` times a unit-variance init) so that the initial prediction is its bias:
    near-zero motion, or the randomly drawn initial intrinsics. Tiny, not zero, so that the
    hidden layers get a gradient from the first step. ``scale`` (if given) multiplies the
    output (the pose groups' metres / radians per unit). Layer names carry the group's name
    (unique in a functional model); the attributes stay ``fc1..``, ``out`` (checkpoint keys).
    """

    def __init__(self, units, outputs: int, out_std: float, bias, seeds: Seeds,
                 scale: float | None = None, **kwargs):
        super().__init__(**kwargs)
        name = self.name
        self.hidden = keep(self, [
            keras.layers.Dense(u, activation="relu", kernel_initializer=he(seeds),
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
        shape = tf.shape(image)
        size = tf.cast(tf.stack([shape[2], shape[1]]), tf.float32)       # (W, H)
        raw = tf.cast(raw, tf.float32)
        focal = tf.math.softplus(raw[:, :2]) * size
        centre = (0.5 + raw[:, 2:]) * size
        return tf.concat([focal, centre], axis=-1)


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
