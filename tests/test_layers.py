"""MaxPoolMask / MaskedUnpool: placement, the tie rule, gradients, XLA, batch sizes, errors,
serialisation. Deconv2D against keras.layers.Conv2DTranspose: outputs,
gradients, FLOPs, dtypes, XLA, rejected arguments. SmallMapConv2D against keras.layers.Conv2D,
and when it runs matmuls or column groups. Gradients as forward convolutions in the layers:
which ops they trace, the "auto" rule. GradientScale: exact forward, scaled gradient. The
convolutions themselves: test_convolutions.py."""
import numpy as np
import pytest
import tensorflow as tf
import keras

from st_monodepth import runtime
from st_monodepth.bench.steps import count_graph_flops
from st_monodepth.convolutions import MATMUL_MAX_PIXELS, flipped_deconv_kernel, same_padding
from st_monodepth.layers import (Deconv2D, GradientScale, MaskedUnpool, MaxPoolMask,
                                 SmallMapConv2D, convolutions_only, pre_flipped_kernels,
                                 set_conv_gradients, stride1_deconvs)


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


# --------------------------------------------------------------------------------------------
# Deconv2D
# --------------------------------------------------------------------------------------------
def _same_random_weights(ref, new, seed):
    """Build both layers on 3 channels and give them the same random weights."""
    rng = np.random.default_rng(seed)
    for layer in (ref, new):
        layer.build((None, None, None, 3))
    weights = [rng.normal(size=w.shape).astype(np.float32) for w in ref.get_weights()]
    ref.set_weights(weights)
    new.set_weights(weights)
    return ref, new


def _twin_transposed(kernel, strides, seed=0, gradients="auto", **kwargs):
    """(keras Conv2DTranspose, Deconv2D computing with forward convs) with the same random
    weights (bias included, so a wrong phase or padding cannot hide behind zeros), built on 3
    channels."""
    ref = keras.layers.Conv2DTranspose(4, kernel, strides=strides, padding="same", **kwargs)
    new = Deconv2D(4, kernel, strides=strides, padding="same", formulation="forward",
                   gradients=gradients, **kwargs)
    return _same_random_weights(ref, new, seed)


@pytest.mark.parametrize("strides", [1, 2])
@pytest.mark.parametrize("kernel", [1, 2, 3, 4, 5, 7, (3, 5)])
@pytest.mark.parametrize("size", [(6, 10), (5, 7), (1, 1)])
def test_deconv2d_equals_the_keras_layer(kernel, strides, size):
    ref, new = _twin_transposed(kernel, strides, activation="relu")
    x = tf.random.stateless_normal([2, *size, 3], seed=[len(size), strides])
    a, b = ref(x).numpy(), new(x).numpy()
    assert b.shape == a.shape == (2, strides * size[0], strides * size[1], 4)
    assert (a > 0).mean() > 0.02                  # the ReLU leaves a real signal to compare
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())
    # Without the ReLU every output counts (also where the ReLU zeroes both).
    ref.activation = new.activation = keras.activations.linear
    a, b = ref(x).numpy(), new(x).numpy()
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())


@pytest.mark.parametrize("kernel", [1, 2, 3, 4, 5, (3, 5)])
def test_deconv2d_on_pre_flipped_kernels_equals_the_keras_layer(kernel):
    # What the SavedModel's depth signature runs: one forward conv on a kernel flipped once
    # ("SAME" padding for odd kernels, explicit for even ones).
    ref, new = _twin_transposed(kernel, 1, activation="relu")
    x = tf.random.stateless_normal([2, 6, 10, 3], seed=[4, 2])
    a = ref(x).numpy()
    assert stride1_deconvs(new) == [new]
    flipped = [tf.Variable(flipped_deconv_kernel(new.kernel))]
    with pre_flipped_kernels(new, flipped):
        b = new(x).numpy()
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())
    assert new.pre_flipped_kernel is None                # restored after the block
    # A kernel that is not its layer's flipped one is changed in the variable, not ignored.
    flipped[0].assign(2.0 * flipped[0])
    with pre_flipped_kernels(new, flipped):
        c = new(x).numpy()
    assert not np.allclose(c, a)


def test_pre_flipped_kernels_must_match_the_stride1_layers():
    stride2 = Deconv2D(4, 3, strides=2, padding="same")
    stride1 = Deconv2D(4, 3, strides=1, padding="same")
    x = tf.zeros([1, 4, 4, 3])
    stride2(x), stride1(x)
    assert stride1_deconvs(stride2) == []
    with pytest.raises(ValueError, match="2 pre-flipped kernels for 1 stride-1"):
        with pre_flipped_kernels(stride1, [stride1.kernel] * 2):
            pass
    # The unflipped kernel [3, 3, 4 out, 3 in] has its channel axes the wrong way round.
    with pytest.raises(ValueError,
                       match=r"pre-flipped kernel \(3, 3, 4, 3\), expected \(3, 3, 3, 4\)"):
        with pre_flipped_kernels(stride1, [stride1.kernel]):
            pass


@pytest.mark.parametrize("gradients", ["forward", "tensorflow"])
@pytest.mark.parametrize("strides", [1, 2])
def test_deconv2d_gradients_equal_the_keras_layer(strides, gradients):
    ref, new = _twin_transposed(5, strides, seed=1, gradients=gradients)
    x = tf.random.stateless_normal([2, 6, 8, 3], seed=[4, 2])
    upstream = tf.random.stateless_normal([2, 6 * strides, 8 * strides, 4], seed=[5, 2])
    _assert_same_gradients(ref, new, x, upstream)


def _assert_same_gradients(ref, new, x, upstream):
    """Input, kernel and bias gradients of ``sum(layer(x) * upstream)`` agree."""
    grads = []
    for layer in (ref, new):
        with tf.GradientTape() as tape:
            tape.watch(x)
            y = tf.reduce_sum(layer(x) * upstream)
        grads.append(tape.gradient(y, [x, layer.kernel, layer.bias]))
    for a, b, name in zip(*grads, ("input", "kernel", "bias")):
        np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=1e-4,
                                   atol=1e-5 * np.abs(a.numpy()).max(), err_msg=name)


@pytest.mark.parametrize("strides", [1, 2])
def test_deconv2d_counts_the_same_flops(strides):
    """The four phases' taps partition the kernel: no multiply-add with a zero is added."""
    counts = []
    for layer in _twin_transposed(7, strides):
        fn = tf.function(lambda x, layer=layer: layer(x))
        counts.append(count_graph_flops(fn.get_concrete_function(
            tf.TensorSpec([1, 8, 12, 3], tf.float32))))
    assert counts[1] == counts[0] > 0


@pytest.mark.parametrize("jit", [False, True])
def test_deconv2d_dynamic_size_and_xla(jit):
    ref, new = _twin_transposed(3, 2)
    fn = tf.function(lambda x: new(x), jit_compile=jit,
                     input_signature=[tf.TensorSpec([None, None, None, 3], tf.float32)])
    for shape in ((1, 4, 6, 3), (3, 5, 2, 3)):
        x = tf.random.stateless_normal(shape, seed=[1, shape[0]])
        np.testing.assert_allclose(fn(x).numpy(), ref(x).numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("make", [
    lambda: Deconv2D(4, 3, strides=2, formulation="forward", dtype="mixed_bfloat16"),
    lambda: SmallMapConv2D(4, 3, strides=2, padding="same", dtype="mixed_bfloat16")],
    ids=["Deconv2D", "SmallMapConv2D"])
def test_new_layers_keep_the_bfloat16_policy(make):
    layer = make()
    out = layer(tf.ones([1, 4, 4, 3]))
    assert out.dtype == tf.bfloat16 and layer.kernel.dtype == tf.float32


@pytest.mark.parametrize("kwargs,named", [
    (dict(padding="valid"), "padding"), (dict(strides=3), "strides"),
    (dict(strides=(1, 2)), "strides"), (dict(dilation_rate=2), "dilation_rate"),
    (dict(strides=2, output_padding=1), "output_padding"),
    (dict(data_format="channels_first"), "data_format"),
    (dict(formulation="fast"), "formulation")])
def test_deconv2d_rejects_what_it_does_not_compute(kwargs, named):
    args = dict(padding="same") | kwargs
    with pytest.raises(ValueError, match=f"deconv.*{named}"):
        Deconv2D(4, 3, name="deconv", **args)


def test_deconv2d_serialises_in_a_keras_model(tmp_path):
    inp = keras.Input((4, 6, 3))
    model = keras.Model(inp, Deconv2D(2, 3, strides=2, name="up", formulation="forward")(inp))
    path = tmp_path / "up.keras"
    model.save(path)
    again = keras.saving.load_model(path)
    assert isinstance(again.get_layer("up"), Deconv2D)
    assert again.get_layer("up").formulation == "forward"
    x = tf.random.stateless_normal([2, 4, 6, 3], seed=[3, 3])
    np.testing.assert_array_equal(again(x), model(x))


def _op_types_for(layer, shape) -> set[str]:
    """Op types of the layer's forward graph and of its input and weight gradients, on inputs
    of ``shape``."""
    @tf.function
    def fn(x):
        with tf.GradientTape() as tape:
            tape.watch(x)
            y = tf.reduce_sum(layer(x))
        return tape.gradient(y, [x, *layer.trainable_weights])
    graph = fn.get_concrete_function(tf.TensorSpec(shape, tf.float32)).graph
    return {op.type for op in graph.get_operations()}


def _op_types(layer) -> set[str]:
    fn = tf.function(lambda x: layer(x))
    graph = fn.get_concrete_function(tf.TensorSpec([1, 4, 6, 3], tf.float32)).graph
    return {op.type for op in graph.get_operations()}


@pytest.mark.parametrize("onednn,expected", [(True, "Conv2DBackpropInput"), (False, "Conv2D")])
def test_deconv2d_auto_runs_the_transposed_op_only_where_onednn_is_on(monkeypatch, onednn,
                                                                       expected):
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: onednn)
    for strides in (1, 2):
        layer = Deconv2D(4, 3, strides=strides)
        assert layer.formulation == "auto" and layer.uses_forward_convs() is not onednn
        ops = _op_types(layer)
        assert expected in ops
        assert ("Conv2D" in ops) is not onednn and ("Conv2DBackpropInput" in ops) is onednn
    assert "Conv2DBackpropInput" in _op_types(Deconv2D(4, 3, formulation="transpose"))
    assert "Conv2DBackpropInput" not in _op_types(Deconv2D(4, 3, formulation="forward"))


@pytest.mark.parametrize("strides", [1, 2])
def test_deconv2d_auto_runs_forward_convolutions_where_xla_compiles_even_with_onednn(
        monkeypatch, strides):
    """XLA never runs oneDNN's kernels, and its CPU backend computes a stride-2 transposed
    convolution (an input-dilated one) with a naive loop."""
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: True)
    layer = Deconv2D(4, 3, strides=strides)
    fn = tf.function(lambda x: layer(x), jit_compile=True)
    graph = fn.get_concrete_function(tf.TensorSpec([1, 4, 6, 3], tf.float32)).graph
    ops = {op.type for op in graph.get_operations()}
    assert "Conv2D" in ops and "Conv2DBackpropInput" not in ops
    assert "Conv2DBackpropInput" in _op_types(layer)      # the same layer outside XLA


# --------------------------------------------------------------------------------------------
# SmallMapConv2D and conv2d_small
# --------------------------------------------------------------------------------------------
def _twin_conv(kernel, strides, padding, max_pixels, seed=0, **kwargs):
    """(keras Conv2D, SmallMapConv2D) with the same random weights, built on 3 channels."""
    ref = keras.layers.Conv2D(4, kernel, strides=strides, padding=padding, **kwargs)
    new = SmallMapConv2D(4, kernel, strides=strides, padding=padding,
                         matmul_max_pixels=max_pixels, **kwargs)
    return _same_random_weights(ref, new, seed)


@pytest.mark.parametrize("kernel,strides,padding,size", [
    (3, 1, "same", (1, 4)), (3, 2, "same", (2, 8)), (1, 1, "valid", (1, 4)),
    (4, 2, "same", (5, 7)), (4, 1, "same", (2, 8)), ((3, 5), (1, 2), "same", (5, 7)),
    (3, (1, 2), "valid", (5, 7)), (3, 2, "valid", (5, 7)), ((3, 5), 1, "valid", (5, 7))])
def test_small_map_conv_equals_the_keras_layer(kernel, strides, padding, size):
    """Odd and even kernels, both paddings (the odd "same" pixel goes after), strides 1, 2
    and (1, 2), maps from 1x4 to 5x7."""
    ref, new = _twin_conv(kernel, strides, padding, max_pixels=64)
    x = tf.random.stateless_normal([2, *size, 3], seed=[size[0], size[1]])
    a, b = ref(x).numpy(), new(x).numpy()
    assert b.shape == a.shape
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())
    ops = _op_types_for(new, [1, *size, 3])
    assert "MatMul" in ops and not {"Conv2D", "Conv2DBackpropInput"} & ops


def test_small_map_conv_keeps_the_convolution_above_the_threshold():
    """16 output pixels or fewer -> matmul; more -> Keras' convolution, exactly as before."""
    ref, new = _twin_conv(3, 1, "same", max_pixels=16)
    assert "MatMul" in _op_types_for(new, [1, 4, 4, 3])
    ops = _op_types_for(new, [1, 4, 5, 3])
    assert "Conv2D" in ops and "MatMul" not in ops
    x = tf.random.stateless_normal([2, 4, 5, 3], seed=[1, 2])
    np.testing.assert_array_equal(new(x), ref(x))


@pytest.mark.parametrize("strides", [1, 2])
def test_small_map_conv_gradients_equal_the_keras_layer(strides):
    ref, new = _twin_conv(3, strides, "same", max_pixels=64, seed=1)
    x = tf.random.stateless_normal([2, 4, 6, 3], seed=[4, 2])
    upstream = tf.random.stateless_normal([2, 4 // strides, 6 // strides, 4], seed=[5, 2])
    _assert_same_gradients(ref, new, x, upstream)


@pytest.mark.parametrize("gradients", ["forward", "tensorflow"])
@pytest.mark.parametrize("kernel,padding", [(3, "same"), (5, "same"), (2, "same"), (3, "valid"),
                                            ((1, 3), "same")])
def test_small_map_conv_gradients_on_large_maps_equal_the_keras_layer(kernel, padding, gradients):
    ref = keras.layers.Conv2D(4, kernel, padding=padding)
    new = SmallMapConv2D(4, kernel, padding=padding, matmul_max_pixels=0, gradients=gradients)
    ref, new = _same_random_weights(ref, new, 3)
    x = tf.random.stateless_normal([3, 7, 9, 3], seed=[4, 3])
    upstream = tf.random.stateless_normal(ref(x).shape, seed=[5, 3])
    _assert_same_gradients(ref, new, x, upstream)


def _flops_by_op_type(concrete_fn) -> dict[str, int]:
    """The FLOP statistics the profiler (and so the bench) counts, summed by op type."""
    from tensorflow.python.framework import ops
    graph, out = concrete_fn.graph, {}
    for op in graph.get_operations():
        try:
            value = ops.get_stats_for_node_def(graph, op.node_def, "flops").value
        except LookupError:                   # no FLOP statistic registered for this op
            continue
        if value:
            out[op.type] = out.get(op.type, 0) + int(value)
    return out


def test_small_map_conv_counts_the_same_flops():
    """The bench's achieved fraction counts FLOPs from the graph: the matmuls over patches
    must register the convolution's multiply-adds, forward and backward. (The matmul form adds
    an AddN of the patch slices' gradients, elementwise and counted too: 9 adds per input
    element, negligible next to the multiply-adds of a real layer.)"""
    counts = []
    for layer in _twin_conv(3, 2, "same", max_pixels=64):
        @tf.function
        def step(x, layer=layer):
            with tf.GradientTape() as tape:
                tape.watch(x)
                y = tf.reduce_sum(layer(x))
            return tape.gradient(y, [x, layer.kernel])
        counts.append(_flops_by_op_type(step.get_concrete_function(
            tf.TensorSpec([2, 4, 8, 3], tf.float32))))
    conv = sum(v for k, v in counts[0].items() if k.startswith("Conv2D"))
    assert conv > 0 and counts[1]["MatMul"] == conv
    assert not any(k.startswith("Conv2D") for k in counts[1])


@pytest.mark.parametrize("jit", [False, True])
def test_small_map_conv_dynamic_size_and_xla(jit):
    """Unknown sizes at trace time run the convolution; known small ones the matmul, also
    under XLA."""
    ref, new = _twin_conv(3, 2, "same", max_pixels=64)
    dynamic = tf.function(lambda x: new(x), jit_compile=jit,
                          input_signature=[tf.TensorSpec([None, None, None, 3], tf.float32)])
    static = tf.function(lambda x: new(x), jit_compile=jit)
    for shape in ((1, 4, 6, 3), (3, 5, 2, 3)):
        x = tf.random.stateless_normal(shape, seed=[1, shape[0]])
        for fn in (dynamic, static):
            np.testing.assert_allclose(fn(x).numpy(), ref(x).numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kwargs,named", [
    (dict(dilation_rate=2), "dilation_rate"), (dict(groups=3, filters=3), "groups"),
    (dict(data_format="channels_first"), "data_format")])
def test_small_map_conv_rejects_what_it_does_not_compute(kwargs, named):
    args = dict(filters=4, kernel_size=3) | kwargs
    with pytest.raises(ValueError, match=f"conv.*{named}"):
        SmallMapConv2D(name="conv", **args)


def test_small_map_conv_serialises_in_a_keras_model(tmp_path):
    inp = keras.Input((4, 6, 3))
    model = keras.Model(inp, SmallMapConv2D(2, 3, strides=2, padding="same", name="c",
                                            matmul_max_pixels=8)(inp))
    path = tmp_path / "c.keras"
    model.save(path)
    again = keras.saving.load_model(path)
    assert isinstance(again.get_layer("c"), SmallMapConv2D)
    assert again.get_layer("c").matmul_max_pixels == 8
    x = tf.random.stateless_normal([2, 4, 6, 3], seed=[3, 3])
    np.testing.assert_array_equal(again(x), model(x))


def test_deconv2d_small_maps_run_as_a_matmul():
    ref, new = _twin_transposed(3, 1)
    assert "MatMul" in _op_types_for(new, [1, 2, 4, 3])
    x = tf.random.stateless_normal([2, 2, 4, 3], seed=[2, 2])
    np.testing.assert_allclose(new(x).numpy(), ref(x).numpy(), rtol=1e-5, atol=1e-5)


def test_convolutions_only_traces_convolutions_and_restores_the_threshold():
    inp = keras.Input((2, 4, 3))
    conv = SmallMapConv2D(4, 3, padding="same", name="c")
    deconv = Deconv2D(4, 3, formulation="forward", name="d")
    model = keras.Model(inp, deconv(conv(inp)))
    shape = [1, 2, 4, 3]
    assert "MatMul" in _op_types_for(model, shape)
    with convolutions_only(model):
        ops = _op_types_for(model, shape)
        assert "MatMul" not in ops and "Conv2D" in ops
    assert conv.matmul_max_pixels == deconv.matmul_max_pixels == MATMUL_MAX_PIXELS
    assert "MatMul" in _op_types_for(model, shape)


@pytest.mark.parametrize("jit", [False, True])
def test_small_map_conv_runs_two_output_layers_on_column_groups(monkeypatch, jit):
    """Where it applies (stride 1, <= 2 outputs, <= 16 inputs, width a multiple of 4, no
    oneDNN kernels) the layer equals Keras' Conv2D, under XLA too; elsewhere, and inside
    convolutions_only, it is Keras' convolution."""
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: False)
    def twin(filters, c_in, **kwargs):
        ref = keras.layers.Conv2D(filters, 3, padding="same", **kwargs)
        new = SmallMapConv2D(filters, 3, padding="same", **kwargs)
        rng = np.random.default_rng(filters + c_in)
        for layer in (ref, new):
            layer.build((None, None, None, c_in))
        weights = [rng.normal(size=w.shape).astype(np.float32) for w in ref.get_weights()]
        ref.set_weights(weights)
        new.set_weights(weights)
        return ref, new

    cases = [(2, 8, 16, {}, True), (1, 16, 8, {}, True), (2, 17, 16, {}, False),
             (3, 8, 16, {}, False), (2, 8, 18, {}, False), (2, 8, 16, dict(strides=2), False)]
    for filters, c_in, width, kwargs, grouped in cases:
        ref, new = twin(filters, c_in, **kwargs)
        x = tf.random.stateless_normal([2, 6, width, c_in], seed=[9, width])
        pads = [same_padding(n, 3, new.strides[0]) for n in (6, width)]
        assert new._on_column_groups(x, new.kernel, pads) == grouped, (filters, c_in, width)
        fn = tf.function(lambda x, new=new: new(x), jit_compile=jit)
        np.testing.assert_allclose(fn(x).numpy(), ref(x).numpy(), rtol=1e-5, atol=1e-5)
    inp = keras.Input((6, 16, 8))
    ref, new = twin(2, 8)
    model = keras.Model(inp, new(inp))
    with convolutions_only(model):
        assert not new._on_column_groups(x, new.kernel, [[1, 1], [1, 1]])
    assert new.column_groups


def test_column_groups_only_where_onednn_kernels_do_not_run(monkeypatch):
    """With oneDNN's ops on, a graph TensorFlow runs convolves the 2-output layer plainly
    (oneDNN's convolution is the faster there); one XLA compiles keeps the column groups."""
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: True)
    layer = SmallMapConv2D(2, 3, padding="same")
    layer.build((None, None, None, 8))
    x = tf.zeros([1, 6, 16, 8])
    pads = [[1, 1], [1, 1]]
    seen = {}

    def probe(x, jit):
        seen[jit] = layer._on_column_groups(x, layer.kernel, pads)
        return x

    for jit in (False, True):
        tf.function(lambda x, jit=jit: probe(x, jit), jit_compile=jit).get_concrete_function(
            tf.TensorSpec(x.shape, tf.float32))
    assert seen == {False: False, True: True}
    assert not layer._on_column_groups(x, layer.kernel, pads)       # eagerly: oneDNN's kernels
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: False)
    assert layer._on_column_groups(x, layer.kernel, pads)


# --------------------------------------------------------------------------------------------
# GradientScale
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("scale", [0.0, 0.3, 1.0])
def test_gradient_scale_is_the_identity_forward_and_scales_the_gradient(scale, jit):
    layer = GradientScale(scale)
    x = tf.constant(np.random.default_rng(0).normal(size=(2, 3, 5, 4)) * 1e3, tf.float32)
    w = tf.constant(np.random.default_rng(1).normal(size=(2, 3, 5, 4)), tf.float32)

    @tf.function(jit_compile=jit)
    def run(x):
        with tf.GradientTape() as tape:
            tape.watch(x)
            y = layer(x)
            loss = tf.reduce_sum(w * y)
        return y, tape.gradient(loss, x)

    y, grad = run(x)
    np.testing.assert_array_equal(y, x)
    np.testing.assert_allclose(grad, scale * w.numpy(), rtol=1e-6)


def test_gradient_scale_rejects_a_negative_scale_and_round_trips():
    with pytest.raises(ValueError, match=r"grad_share: the gradient scale must be >= 0, got -1"):
        GradientScale(-1, name="grad_share")
    clone = GradientScale.from_config(GradientScale(0.25, name="g").get_config())
    assert (clone.name, clone.scale) == ("g", 0.25)


# --------------------------------------------------------------------------------------------
# Gradients as forward convolutions
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [
    lambda g: SmallMapConv2D(4, 3, padding="same", gradients=g),
    lambda g: SmallMapConv2D(2, 3, padding="same", gradients=g),        # on column groups
    lambda g: Deconv2D(4, 3, strides=1, formulation="forward", gradients=g),
    lambda g: Deconv2D(4, 3, strides=2, formulation="forward", gradients=g)])
def test_forward_gradients_trace_no_backprop_kernels(monkeypatch, make):
    # Column groups run only where oneDNN's kernels do not (the second case).
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: False)
    backprop = {"Conv2DBackpropInput", "Conv2DBackpropFilter"}
    assert not backprop & _op_types_for(make("forward"), [2, 8, 16, 3])
    assert backprop <= _op_types_for(make("tensorflow"), [2, 8, 16, 3])


def test_strided_convolutions_keep_tensorflows_gradients():
    ops = _op_types_for(SmallMapConv2D(4, 3, strides=2, padding="same", gradients="forward"),
                             [2, 8, 16, 3])
    assert {"Conv2DBackpropInput", "Conv2DBackpropFilter"} <= ops


@pytest.mark.parametrize("onednn", [True, False])
def test_auto_gradients_are_forward_convolutions_only_on_cpus_without_onednn(monkeypatch,
                                                                            onednn):
    import st_monodepth.layers as layers_module
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: onednn)
    layer = SmallMapConv2D(4, 3, padding="same")
    assert layer.gradients == "auto"
    assert ("Conv2DBackpropFilter" in _op_types_for(layer, [2, 8, 16, 3])) is onednn
    # A GPU keeps its own gradient kernels whatever oneDNN says.
    monkeypatch.setattr(tf.config, "list_physical_devices",
                        lambda kind=None: ["GPU:0"] if kind == "GPU" else [])
    assert not layers_module.uses_forward_gradients("auto")
    assert layers_module.uses_forward_gradients("forward")


def test_conv_gradients_are_set_on_every_layer_and_checked():
    inp = keras.Input((8, 16, 3))
    a, b = SmallMapConv2D(4, 3, padding="same"), Deconv2D(4, 3, formulation="forward")
    model = keras.Model(inp, b(a(inp)))
    set_conv_gradients(model, "tensorflow")
    assert a.gradients == b.gradients == "tensorflow"
    with pytest.raises(ValueError,
                       match=r"model.conv_gradients must be one of \['auto'.*got 'fast'"):
        set_conv_gradients(model, "fast")
    for make in (SmallMapConv2D, Deconv2D):
        with pytest.raises(ValueError, match=r"gradients='fast' \(one of"):
            make(4, 3, gradients="fast")
    assert Deconv2D.from_config(b.get_config()).gradients == "tensorflow"
