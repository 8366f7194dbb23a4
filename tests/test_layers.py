"""MaxPoolMask / MaskedUnpool: placement, the tie rule, gradients, XLA, batch sizes, errors,
serialisation."""
import numpy as np
import pytest
import tensorflow as tf
import keras

from st_monodepth.layers import MaskedUnpool, MaxPoolMask


def _reference_unpool(values: np.ndarray, pre_pool: np.ndarray) -> np.ndarray:
    """Plain NumPy definition: in every 2x2 window of ``pre_pool``, each element equal to the
    window's maximum receives that window's value; everything else is 0."""
    b, h, w, c = pre_pool.shape
    windows = pre_pool.reshape(b, h // 2, 2, w // 2, 2, c)
    is_max = windows == windows.max(axis=(2, 4), keepdims=True)
    out = np.where(is_max, values[:, :, None, :, None, :], 0).astype(values.dtype)
    return out.reshape(b, h, w, c)


def _argmax_scatter(values: np.ndarray, pre_pool: np.ndarray) -> np.ndarray:
    """SegNet's original formulation: tf.nn.max_pool_with_argmax + scatter_nd."""
    _, argmax = tf.nn.max_pool_with_argmax(pre_pool, 2, 2, "VALID", include_batch_in_index=True)
    flat = tf.scatter_nd(tf.reshape(argmax, [-1, 1]), tf.reshape(values, [-1]),
                         [int(np.prod(pre_pool.shape))])
    return tf.reshape(flat, pre_pool.shape).numpy()


def _distinct(shape, seed=0) -> np.ndarray:
    """Values without ties, so that every 2x2 window has one well-defined maximum."""
    rng = np.random.default_rng(seed)
    return rng.permutation(int(np.prod(shape))).reshape(shape).astype(np.float32) / 100.0


@pytest.mark.parametrize("batch", [1, 3, 5])
def test_without_ties_it_equals_argmax_pooling_and_scatter(batch):
    shape = (batch, 6, 8, 4)
    x = _distinct(shape, seed=batch)
    pooled, mask = MaxPoolMask()(tf.constant(x))
    assert pooled.shape == (batch, 3, 4, 4) and mask.dtype == tf.bool and mask.shape == shape
    np.testing.assert_array_equal(pooled, tf.nn.max_pool2d(x, 2, 2, "VALID"))
    # Exactly one marked element per window, at its maximum.
    assert int(tf.reduce_sum(tf.cast(mask, tf.int32))) == pooled.numpy().size
    # Unpool other values than the maxima, so a "compare values" shortcut would fail.
    values = np.random.default_rng(1).normal(size=pooled.shape).astype(np.float32)
    out = MaskedUnpool()(tf.constant(values), mask).numpy()
    np.testing.assert_array_equal(out, _argmax_scatter(values, x))
    np.testing.assert_array_equal(out, _reference_unpool(values, x))


def test_tie_rule_every_tied_maximum_receives_the_value():
    # One window per case: a unique maximum, a two-way tie, a four-way tie (flat input).
    x = np.array([[[[1.0], [5.0], [2.0], [2.0], [3.0], [3.0]],
                   [[0.0], [2.0], [1.0], [0.5], [3.0], [3.0]]]], np.float32)   # [1, 2, 6, 1]
    values = np.array([[[[10.0], [20.0], [30.0]]]], np.float32)                 # [1, 1, 3, 1]
    pooled, mask = MaxPoolMask()(tf.constant(x))
    out = MaskedUnpool()(tf.constant(values), mask).numpy()[0, :, :, 0]
    np.testing.assert_array_equal(out, [[0, 10, 20, 20, 30, 30],
                                        [0, 0, 0, 0, 30, 30]])
    np.testing.assert_array_equal(out[None, :, :, None], _reference_unpool(values, x))
    # A flat map unpools to the nearest-neighbour upsampling of the values.
    flat = np.zeros((2, 4, 6, 3), np.float32)
    v = np.random.default_rng(0).normal(size=(2, 2, 3, 3)).astype(np.float32)
    _, m = MaxPoolMask()(tf.constant(flat))
    np.testing.assert_array_equal(MaskedUnpool()(tf.constant(v), m),
                                  np.repeat(np.repeat(v, 2, axis=1), 2, axis=2))


def test_unpool_gradient_matches_numeric():
    shape = (2, 4, 6, 3)
    x = tf.constant(_distinct(shape), tf.float64)
    pooled, mask = MaxPoolMask()(x)
    unpool = MaskedUnpool()
    theoretical, numeric = tf.test.compute_gradient(lambda v: unpool(v, mask), [pooled])
    np.testing.assert_allclose(theoretical[0], numeric[0], atol=1e-6)
    assert np.abs(theoretical[0]).sum() == pooled.numpy().size   # one 1 per value


def test_pool_then_unpool_gradient_reaches_the_input_maxima():
    shape = (2, 4, 6, 3)
    x = tf.constant(_distinct(shape), tf.float64)
    pool, unpool = MaxPoolMask(), MaskedUnpool()

    def roundtrip(inp):
        pooled, mask = pool(inp)
        return unpool(pooled * pooled, mask)

    theoretical, numeric = tf.test.compute_gradient(roundtrip, [x])
    np.testing.assert_allclose(theoretical[0], numeric[0], atol=1e-5)


@pytest.mark.parametrize("jit", [False, True])
def test_dynamic_batch_and_size_under_tf_function_and_xla(jit):
    pool, unpool = MaxPoolMask(), MaskedUnpool()

    @tf.function(input_signature=[tf.TensorSpec([None, None, None, 2], tf.float32)],
                 jit_compile=jit)
    def roundtrip(x):
        pooled, mask = pool(x)
        return unpool(pooled, mask)

    for batch, h, w in ((1, 4, 4), (3, 6, 10), (5, 2, 8)):
        x = _distinct((batch, h, w, 2), seed=batch)
        pooled = tf.nn.max_pool2d(x, 2, 2, "VALID").numpy()
        np.testing.assert_array_equal(roundtrip(tf.constant(x)), _reference_unpool(pooled, x))


def test_odd_sizes_and_mismatched_shapes_are_rejected_clearly():
    with pytest.raises(ValueError, match=r"divisible by 2.*height=5"):
        MaxPoolMask()(tf.zeros([1, 5, 4, 1]))
    with pytest.raises(ValueError, match=r"width=7"):
        MaxPoolMask()(tf.zeros([2, 4, 7, 1]))
    pool = MaxPoolMask()
    fn = tf.function(lambda x: pool(x)[0],
                     input_signature=[tf.TensorSpec([None, None, None, 1], tf.float32)])
    with pytest.raises(tf.errors.InvalidArgumentError, match="divisible by 2"):
        fn(tf.zeros([1, 6, 3, 1]))
    pooled, mask = MaxPoolMask()(tf.zeros([1, 4, 4, 1]))
    with pytest.raises(ValueError, match="not twice"):
        MaskedUnpool()(tf.zeros([1, 3, 2, 1]), mask)
    with pytest.raises(ValueError, match="channels"):
        MaskedUnpool()(tf.zeros([1, 2, 2, 3]), mask)


def test_bfloat16_values_keep_their_dtype():
    x = tf.constant(_distinct((2, 4, 4, 3)), tf.bfloat16)
    pooled, mask = MaxPoolMask()(x)
    out = MaskedUnpool()(pooled, mask)
    assert pooled.dtype == tf.bfloat16 and out.dtype == tf.bfloat16
    x32 = tf.cast(x, tf.float32).numpy()
    np.testing.assert_array_equal(
        tf.cast(out, tf.float32), _reference_unpool(tf.cast(pooled, tf.float32).numpy(), x32))


def test_converts_to_litert_with_builtin_ops_only():
    pool, unpool = MaxPoolMask(), MaskedUnpool()

    @tf.function(input_signature=[tf.TensorSpec([1, 4, 6, 2], tf.float32)])
    def roundtrip(x):
        pooled, mask = pool(x)
        return unpool(pooled * 2.0, mask)

    converter = tf.lite.TFLiteConverter.from_concrete_functions(
        [roundtrip.get_concrete_function()])
    converter.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS]
    interpreter = tf.lite.Interpreter(model_content=converter.convert())
    interpreter.allocate_tensors()
    x = _distinct((1, 4, 6, 2))
    x[0, :2, :2, 0] = 1.0                                     # a four-way tie
    inp, out = interpreter.get_input_details()[0], interpreter.get_output_details()[0]
    interpreter.set_tensor(inp["index"], x)
    interpreter.invoke()
    np.testing.assert_array_equal(interpreter.get_tensor(out["index"]), roundtrip(x))


def test_layers_serialise_in_a_keras_model(tmp_path):
    inp = keras.Input((4, 6, 2))
    pooled, mask = MaxPoolMask(name="pool")(inp)
    out = MaskedUnpool(name="unpool")(pooled, mask)
    model = keras.Model(inp, out)
    x = _distinct((3, 4, 6, 2))
    path = tmp_path / "unpool.keras"
    model.save(path)
    again = keras.saving.load_model(path)
    np.testing.assert_array_equal(again(x), model(x))
    for layer in (MaxPoolMask(name="a"), MaskedUnpool(name="b")):
        clone = type(layer).from_config(layer.get_config())
        assert clone.name == layer.name
