"""SegNet-style max-pooling "indices" and the matching max-unpooling, as Keras 3 layers.

The decoder unpools with the encoder's max-pooling indices. Rather than flat argmax indices
(``tf.nn.max_pool_with_argmax``) and a scatter, the indices are kept as a boolean **mask** of
the pre-pool map: ``mask = (x == up(maxpool2x2(x)))``, and unpooling places each value where
the mask of its 2x2 window is set: ``where(mask, up(values), 0)``, with ``up`` the
nearest-neighbour 2x upsampling. Only max pooling, comparisons and selects are involved, so
the same graph

* compiles with XLA (``MaxPoolWithArgmax`` has no XLA kernel on CPU or GPU),
* converts to LiteRT (TFLite) with builtin ops only and to ONNX (the argmax op is not a
  TFLite builtin; with it, the converter needs the Flex delegate),
* runs about as fast as the argmax formulation on this CPU (docs/architecture.md).

**Tie rule.** Where several elements of one 2x2 window equal its maximum exactly, *every*
one of them receives the value (the argmax formulation kept only the first in row-major
order). For continuous activations ties have probability zero; they happen where the input
is exactly flat, e.g. a saturated sky or an all-constant test image, and there the unpooled
map is simply the nearest-upsampled one. The rule is the same in training, in the SavedModel
and in every export, because they all run this graph; ``tests/test_layers.py`` checks it.

Sizes: H and W must be even (odd sizes are rejected rather than padded: a padded pool would
make the two sides disagree about which window an element belongs to).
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


def upsample2(x: tf.Tensor) -> tf.Tensor:
    """Nearest-neighbour 2x upsampling of ``[B, h, w, C]`` to ``[B, 2h, 2w, C]``."""
    return tf.repeat(tf.repeat(x, 2, axis=1), 2, axis=2)


@keras.saving.register_keras_serializable(package="st_monodepth")
class MaxPoolMask(keras.layers.Layer):
    """Where the maxima of the 2x2 stride-2 windows are: the unpooling "indices".

    Input ``[B, H, W, C]`` (H, W even), any float dtype. Returns ``(pooled, mask)``:
    ``pooled`` ``[B, H/2, W/2, C]`` is the 2x2 max pool; ``mask`` ``[B, H, W, C]`` bool is
    True where an element equals the maximum of its window (all of them on ties; module
    docstring). Gradients flow to the input through ``pooled``; ``mask`` has none.
    """

    def __init__(self, **kwargs):
        # Pooling is exact in any float dtype: never cast the input to the layer's policy.
        kwargs.setdefault("autocast", False)
        super().__init__(**kwargs)

    def compute_output_spec(self, inputs):
        b, h, w, c = inputs.shape
        half = lambda n: None if n is None else n // 2
        return (keras.KerasTensor((b, half(h), half(w), c), dtype=inputs.dtype),
                keras.KerasTensor(inputs.shape, dtype="bool"))

    def call(self, inputs):
        _check_even(inputs.shape[1], inputs.shape[2], self.name)
        with tf.control_dependencies(_assert_even_dynamic(inputs, self.name)):
            pooled = tf.nn.max_pool2d(inputs, ksize=2, strides=2, padding="VALID")
        mask = tf.equal(inputs, upsample2(tf.stop_gradient(pooled)))
        return pooled, mask


@keras.saving.register_keras_serializable(package="st_monodepth")
class MaskedUnpool(keras.layers.Layer):
    """Inverse of ``MaxPoolMask``: each value goes back to its window's maximum.

    ``call(values, mask)``:

    * ``values`` ``[B, h, w, C]``: what to put back (e.g. decoder features with C channels).
    * ``mask`` ``[B, 2h, 2w, C]`` bool from ``MaxPoolMask`` on the pre-pool map.

    Returns ``[B, 2h, 2w, C]`` in the values' dtype: each value at the masked position(s) of
    its 2x2 window, zeros elsewhere. The gradient w.r.t. ``values`` is the output gradient
    summed over those positions.
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("autocast", False)   # keep the values' dtype as given
        super().__init__(**kwargs)

    def compute_output_spec(self, values, mask):
        b, h, w, c = values.shape
        double = lambda n: None if n is None else 2 * n
        return keras.KerasTensor((b, double(h), double(w), c), dtype=values.dtype)

    def call(self, values, mask):
        if len(values.shape) != 4 or len(mask.shape) != 4:
            raise ValueError(f"{self.name}: values and mask must be [B, h, w, C] and "
                             f"[B, 2h, 2w, C], got {values.shape} and {mask.shape}")
        for axis, name in ((1, "height"), (2, "width"), (3, "channels")):
            have, want = values.shape[axis], mask.shape[axis]
            factor = 1 if axis == 3 else 2
            if have is not None and want is not None and want != factor * have:
                raise ValueError(f"{self.name}: mask {name} {want} is not "
                                 f"{'equal to' if factor == 1 else 'twice'} the values' "
                                 f"{name} {have} (values {values.shape}, mask {mask.shape})")
        up = upsample2(values)
        return tf.where(mask, up, tf.zeros([], values.dtype))
