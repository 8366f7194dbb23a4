"""SegNet-style max pooling with indices, and the matching max-unpooling, as Keras 3 layers.

``MaxPoolWithArgmax`` wraps ``tf.nn.max_pool_with_argmax`` (2x2 windows, stride 2, VALID) and
returns the pooled map together with the flat position of every maximum. ``MaxUnpool`` puts
values back at those positions of a map of the pre-pool size and fills the rest with zeros.

Both are tied to the TensorFlow backend (``keras.ops`` has no argmax pooling), and
``MaxPoolWithArgmax`` has **no XLA kernel** (on CPU or GPU): a graph containing it fails to
compile with ``jit_compile=True``. Every ``tf.function`` / ``model.compile`` around a model
using these layers must pass ``jit_compile=False`` (on this CPU XLA is slower anyway; see
docs/architecture.md).

Index format. With ``include_batch_in_index=True`` the index of input element
``[b, y, x, c]`` of a ``[B, H, W, C]`` map is ``((b * H + y) * W + x) * C + c``. It is always
relative to the *unpadded* input, which is why odd sizes are rejected here rather than padded
(a SAME-padded pool would make the unpool's idea of W disagree with the pool's).
"""
from __future__ import annotations

import keras
import tensorflow as tf


def _check_even(height, width, what: str) -> None:
    """Raise a clear error for static spatial sizes that a 2x2/2 pool cannot halve exactly."""
    bad = [f"{name}={size}" for name, size in (("height", height), ("width", width))
           if size is not None and int(size) % 2 != 0]
    if bad:
        raise ValueError(f"{what}: spatial size must be divisible by 2 for 2x2 stride-2 "
                         f"pooling, got {', '.join(bad)}")


def _assert_even_dynamic(x: tf.Tensor, what: str) -> list:
    """Run-time version of ``_check_even`` for shapes only known when the graph runs."""
    shape = tf.shape(x)
    return [tf.debugging.assert_equal(
        shape[axis] % 2, 0,
        message=f"{what}: spatial size must be divisible by 2 for 2x2 stride-2 pooling")
        for axis, static in ((1, x.shape[1]), (2, x.shape[2])) if static is None]


@keras.saving.register_keras_serializable(package="st_monodepth")
class MaxPoolWithArgmax(keras.layers.Layer):
    """2x2 max pooling with stride 2 that also returns where each maximum was.

    Input ``[B, H, W, C]`` (H and W even). Returns ``(pooled, argmax)``: ``pooled`` is
    ``[B, H/2, W/2, C]`` in the input dtype, ``argmax`` the same shape, int64, flat indices
    ``((b * H + y) * W + x) * C + c`` into the input (batch included, so any batch size and a
    dynamic batch work without offsets). Gradients flow to the input through ``pooled``
    (TensorFlow's MaxPoolGradWithArgmax); ``argmax`` is integer and has none.

    No XLA kernel: use ``jit_compile=False``.
    """

    def __init__(self, **kwargs):
        # Pooling is exact in any float dtype: never cast the input to the layer's policy
        # (under mixed precision a float32 input stays float32 and its argmax is unchanged).
        kwargs.setdefault("autocast", False)
        super().__init__(**kwargs)

    def compute_output_spec(self, inputs):
        b, h, w, c = inputs.shape
        half = lambda n: None if n is None else n // 2
        out = (b, half(h), half(w), c)
        return (keras.KerasTensor(out, dtype=inputs.dtype),
                keras.KerasTensor(out, dtype="int64"))

    def call(self, inputs):
        _check_even(inputs.shape[1], inputs.shape[2], self.name)
        with tf.control_dependencies(_assert_even_dynamic(inputs, self.name)):
            pooled, argmax = tf.nn.max_pool_with_argmax(
                inputs, ksize=2, strides=2, padding="VALID", include_batch_in_index=True)
        return pooled, argmax

    def get_config(self):
        return super().get_config()


@keras.saving.register_keras_serializable(package="st_monodepth")
class MaxUnpool(keras.layers.Layer):
    """Inverse of ``MaxPoolWithArgmax``: scatter values back to their argmax positions.

    ``call(values, argmax, output_shape=None)``:

    * ``values`` ``[B, h, w, C]``: what to put back (e.g. decoder features with C channels).
    * ``argmax`` ``[B, h, w, C]`` int64 from ``MaxPoolWithArgmax`` on a ``[B, 2h, 2w, C]`` map.
    * ``output_shape``: the pre-pool shape, ``(H, W)`` or ``(B, H, W, C)`` (ints or a shape
      tensor), checked against ``(2h, 2w)``. Passing it documents and verifies which map the
      indices belong to; ``None`` means ``(2h, 2w)``.

    Returns ``[B, 2h, 2w, C]``: each value at its argmax position, zeros elsewhere. The
    gradient w.r.t. ``values`` is the output gradient read at the argmax positions.

    Implementation (measured on this CPU, forward+backward, see docs/architecture.md): rather
    than ``tf.scatter_nd`` into a zero buffer, every output pixel *selects* the pooled value of
    its own 2x2 window if its position inside the window is the window's argmax. A 2x2/2 VALID
    pool's argmax always lies inside its window, so this is exactly the scatter, one position
    per window, no tie ambiguity (unlike comparing values), and about 1.5x faster than
    scatter_nd for the large early-layer maps (equal for small ones).
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("autocast", False)   # keep the values' dtype as given
        super().__init__(**kwargs)

    def compute_output_spec(self, values, argmax, output_shape=None):
        b, h, w, c = values.shape
        double = lambda n: None if n is None else 2 * n
        return keras.KerasTensor((b, double(h), double(w), c), dtype=values.dtype)

    def call(self, values, argmax, output_shape=None):
        if len(values.shape) != 4 or len(argmax.shape) != 4:
            raise ValueError(f"{self.name}: values and argmax must be [B, h, w, C], got "
                             f"{values.shape} and {argmax.shape}")
        if None not in tuple(values.shape[1:]) + tuple(argmax.shape[1:]) \
                and tuple(values.shape[1:]) != tuple(argmax.shape[1:]):
            raise ValueError(f"{self.name}: values {values.shape} and argmax {argmax.shape} "
                             f"differ in shape")
        argmax = tf.cast(argmax, tf.int64)
        dyn = tf.shape(values)
        h, w, c = dyn[1], dyn[2], dyn[3]
        checks = []
        if output_shape is not None:
            out_hw = self._output_hw(output_shape)
            static = [tf.get_static_value(v) for v in out_hw]
            for name, target, have in (("height", static[0], values.shape[1]),
                                       ("width", static[1], values.shape[2])):
                if target is not None and int(target) % 2 != 0:
                    raise ValueError(f"{self.name}: pre-pool {name} {int(target)} is odd; "
                                     f"2x2 stride-2 pooling needs even sizes")
                if target is not None and have is not None and int(target) != 2 * have:
                    raise ValueError(f"{self.name}: pre-pool {name} {int(target)} is not twice "
                                     f"the pooled {name} {have}")
            checks.append(tf.debugging.assert_equal(
                tf.stack([tf.cast(out_hw[0], tf.int32), tf.cast(out_hw[1], tf.int32)]),
                tf.stack([2 * h, 2 * w]),
                message=f"{self.name}: pre-pool size must be twice the pooled size"))
        with tf.control_dependencies(checks):
            # flat = ((b*H + y)*W + x)*C + c  =>  pos = (b*H + y)*W + x. With H and W even,
            # pos % 2 is x % 2 and (pos // W) % 2 is y % 2: the argmax's place in its window.
            pos = argmax // tf.cast(c, tf.int64)
            width = tf.cast(2 * w, tf.int64)
            slot = tf.cast(((pos // width) % 2) * 2 + pos % 2, tf.int8)       # [B, h, w, C]
        # The same 0..3 slot number for every pixel of the output, from its own row/column.
        rows = tf.reshape(tf.range(2 * h) % 2, [1, -1, 1, 1])
        cols = tf.reshape(tf.range(2 * w) % 2, [1, 1, -1, 1])
        own_slot = tf.cast(rows * 2 + cols, tf.int8)                           # [1, H, W, 1]
        keep = tf.equal(_upsample2(slot), own_slot)
        return tf.where(keep, _upsample2(values), tf.zeros([], values.dtype))

    @staticmethod
    def _output_hw(output_shape):
        if isinstance(output_shape, (tuple, list)) and len(output_shape) in (2, 4):
            return (output_shape[0], output_shape[1]) if len(output_shape) == 2 \
                else (output_shape[1], output_shape[2])
        t = tf.convert_to_tensor(output_shape)
        if t.shape.rank != 1 or t.shape[0] not in (2, 4):
            raise ValueError(f"output_shape must be (H, W) or (B, H, W, C), got {output_shape}")
        return (t[0], t[1]) if t.shape[0] == 2 else (t[1], t[2])

    def get_config(self):
        return super().get_config()


def _upsample2(x: tf.Tensor) -> tf.Tensor:
    """Nearest-neighbour 2x upsampling of ``[B, h, w, C]`` to ``[B, 2h, 2w, C]``."""
    return tf.repeat(tf.repeat(x, 2, axis=1), 2, axis=2)
