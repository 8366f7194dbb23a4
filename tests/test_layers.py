"""MaxPoolWithArgmax / MaxUnpool: placement, gradients, batch sizes, errors, serialisation."""
import numpy as np
import pytest
import tensorflow as tf
import keras

from st_monodepth.layers import MaxPoolWithArgmax, MaxUnpool


def _reference_unpool(values: np.ndarray, argmax: np.ndarray, shape) -> np.ndarray:
    """Plain NumPy scatter: the definition the layer must match."""
    out = np.zeros(int(np.prod(shape)), values.dtype)
    out[argmax.reshape(-1)] = values.reshape(-1)
    return out.reshape(shape)


def _distinct(shape, seed=0) -> np.ndarray:
    """Values without ties, so that every 2x2 window has one well-defined maximum."""
    rng = np.random.default_rng(seed)
    return rng.permutation(int(np.prod(shape))).reshape(shape).astype(np.float32) / 100.0


@pytest.mark.parametrize("batch", [1, 3, 5])
def test_pool_and_unpool_put_each_value_back_at_its_argmax(batch):
    shape = (batch, 6, 8, 4)
    x = _distinct(shape, seed=batch)
    pooled, argmax = MaxPoolWithArgmax()(tf.constant(x))
    assert pooled.shape == (batch, 3, 4, 4) and argmax.dtype == tf.int64
    np.testing.assert_array_equal(pooled, tf.nn.max_pool2d(x, 2, 2, "VALID"))
    # The indices include the batch and point at the maxima of the input.
    np.testing.assert_array_equal(x.reshape(-1)[argmax.numpy().reshape(-1)],
                                  pooled.numpy().reshape(-1))
    # Unpool other values than the maxima, so a "compare values" shortcut would fail.
    values = np.random.default_rng(1).normal(size=pooled.shape).astype(np.float32)
    out = MaxUnpool()(tf.constant(values), argmax, output_shape=shape)
    expected = _reference_unpool(values, argmax.numpy(), shape)
    np.testing.assert_array_equal(out, expected)
    # Exactly one non-zero per 2x2 window, zeros elsewhere.
    assert np.count_nonzero(out.numpy()) == values.size
    np.testing.assert_array_equal(
        out, tf.reshape(tf.scatter_nd(tf.reshape(argmax, [-1, 1]), tf.reshape(values, [-1]),
                                      [int(np.prod(shape))]), shape))


def test_unpool_gradient_matches_numeric():
    shape = (2, 4, 6, 3)
    x = tf.constant(_distinct(shape), tf.float64)
    pooled, argmax = MaxPoolWithArgmax()(x)
    unpool = MaxUnpool()
    theoretical, numeric = tf.test.compute_gradient(
        lambda v: unpool(v, argmax, output_shape=shape), [pooled])
    np.testing.assert_allclose(theoretical[0], numeric[0], atol=1e-6)
    assert np.abs(theoretical[0]).sum() == pooled.numpy().size   # one 1 per value


def test_pool_then_unpool_gradient_reaches_the_input_maxima():
    shape = (2, 4, 6, 3)
    x = tf.constant(_distinct(shape), tf.float64)
    pool, unpool = MaxPoolWithArgmax(), MaxUnpool()

    def roundtrip(inp):
        pooled, argmax = pool(inp)
        return unpool(pooled * pooled, argmax, output_shape=tf.shape(inp))

    theoretical, numeric = tf.test.compute_gradient(roundtrip, [x])
    np.testing.assert_allclose(theoretical[0], numeric[0], atol=1e-5)


def test_dynamic_batch_and_size_under_tf_function():
    pool, unpool = MaxPoolWithArgmax(), MaxUnpool()

    @tf.function(input_signature=[tf.TensorSpec([None, None, None, 2], tf.float32)],
                 jit_compile=False)  # MaxPoolWithArgmax has no XLA kernel
    def roundtrip(x):
        pooled, argmax = pool(x)
        return unpool(pooled, argmax, output_shape=tf.shape(x))

    for batch, h, w in ((1, 4, 4), (3, 6, 10), (5, 2, 8)):
        x = _distinct((batch, h, w, 2), seed=batch)
        pooled, argmax = tf.nn.max_pool_with_argmax(x, 2, 2, "VALID",
                                                    include_batch_in_index=True)
        np.testing.assert_array_equal(roundtrip(tf.constant(x)),
                                      _reference_unpool(pooled.numpy(), argmax.numpy(), x.shape))


def test_odd_sizes_are_rejected_clearly():
    with pytest.raises(ValueError, match=r"divisible by 2.*height=5"):
        MaxPoolWithArgmax()(tf.zeros([1, 5, 4, 1]))
    with pytest.raises(ValueError, match=r"width=7"):
        MaxPoolWithArgmax()(tf.zeros([2, 4, 7, 1]))
    pool = MaxPoolWithArgmax()
    fn = tf.function(lambda x: pool(x)[0],
                     input_signature=[tf.TensorSpec([None, None, None, 1], tf.float32)])
    with pytest.raises(tf.errors.InvalidArgumentError, match="divisible by 2"):
        fn(tf.zeros([1, 6, 3, 1]))
    pooled, argmax = MaxPoolWithArgmax()(tf.zeros([1, 4, 4, 1]))
    with pytest.raises(ValueError, match="not twice"):
        MaxUnpool()(pooled, argmax, output_shape=(6, 4))
    with pytest.raises(ValueError, match="odd"):
        MaxUnpool()(pooled, argmax, output_shape=(5, 4))


def test_bfloat16_values_keep_their_dtype():
    x = tf.constant(_distinct((2, 4, 4, 3)), tf.bfloat16)
    pooled, argmax = MaxPoolWithArgmax()(x)
    out = MaxUnpool()(pooled, argmax, output_shape=x.shape)
    assert pooled.dtype == tf.bfloat16 and out.dtype == tf.bfloat16
    np.testing.assert_array_equal(
        tf.cast(out, tf.float32),
        _reference_unpool(tf.cast(pooled, tf.float32).numpy(), argmax.numpy(), x.shape))


def test_layers_serialise_in_a_keras_model(tmp_path):
    inp = keras.Input((4, 6, 2))
    pooled, argmax = MaxPoolWithArgmax(name="pool")(inp)
    out = MaxUnpool(name="unpool")(pooled, argmax)
    model = keras.Model(inp, out)
    x = _distinct((3, 4, 6, 2))
    path = tmp_path / "unpool.keras"
    model.save(path)
    again = keras.saving.load_model(path)
    np.testing.assert_array_equal(again(x), model(x))
    for layer in (MaxPoolWithArgmax(name="a"), MaxUnpool(name="b")):
        clone = type(layer).from_config(layer.get_config())
        assert clone.name == layer.name
