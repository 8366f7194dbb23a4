"""The plain-TensorFlow convolutions of st_monodepth.convolutions against tf.nn.conv2d:
"same" padding, matmuls over patches, column groups (values and gradients, what they refuse),
and gradients as forward convolutions (also under XLA)."""
import numpy as np
import pytest
import tensorflow as tf

from st_monodepth.convolutions import (conv2d_column_groups, conv2d_forward_gradients,
                                       conv2d_small, same_padding)


@pytest.mark.parametrize("size,strides", [(s, st) for s in (9, 8) for st in (1, 2, 3)])
@pytest.mark.parametrize("kernel", [1, 2, 3, 4, 5])
def test_same_padding_follows_tensorflow(size, strides, kernel):
    x = tf.ones([1, size, 1, 1])
    k = tf.ones([kernel, 1, 1, 1])
    pads = same_padding(size, kernel, strides)
    explicit = tf.nn.conv2d(x, k, [1, strides, 1, 1], [[0, 0], pads, [0, 0], [0, 0]])
    np.testing.assert_array_equal(explicit, tf.nn.conv2d(x, k, [1, strides, 1, 1], "SAME"))


def test_conv2d_small_matches_conv2d_with_explicit_pads():
    x = tf.random.stateless_normal([2, 3, 5, 2], seed=[7, 7])
    k = tf.random.stateless_normal([3, 2, 2, 4], seed=[8, 8])
    pads = [[2, 0], [1, 3]]
    ref = tf.nn.conv2d(x, k, [1, 2, 1, 1], [[0, 0], *pads, [0, 0]])
    np.testing.assert_allclose(conv2d_small(x, k, (2, 1), pads, max_pixels=100).numpy(),
                               ref.numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kernel,pads", [((3, 3), [[1, 1], [1, 1]]), ((1, 1), [[0, 0], [0, 0]]),
                                         ((5, 5), [[2, 2], [2, 2]]), ((2, 3), [[0, 1], [1, 1]]),
                                         ((3, 4), [[0, 0], [1, 2]])])
@pytest.mark.parametrize("c_in,c_out,group", [(1, 1, 4), (3, 2, 4), (8, 2, 2), (2, 3, 8)])
def test_column_groups_equal_the_convolution_and_its_gradients(kernel, pads, c_in, c_out, group):
    x = tf.random.stateless_normal([2, 5, 16, c_in], seed=[4, c_in])
    k = tf.random.stateless_normal([*kernel, c_in, c_out], seed=[5, c_out])
    g = tf.random.stateless_normal([2, 5 + sum(pads[0]) - kernel[0] + 1, 16, c_out], seed=[6, 6])

    def run(f):
        with tf.GradientTape() as tape:
            tape.watch([x, k])
            y = f(x, k)
            loss = tf.reduce_sum(y * g)
        return [y, *tape.gradient(loss, [x, k])]

    ref = run(lambda x, k: tf.nn.conv2d(x, k, 1, [[0, 0], *pads, [0, 0]]))
    new = run(lambda x, k: conv2d_column_groups(x, k, pads, group))
    for a, b in zip(new, ref):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-5, atol=1e-5)


def test_column_groups_refuse_what_they_do_not_compute():
    x, k = tf.zeros([1, 4, 10, 2]), tf.zeros([3, 3, 2, 2])
    with pytest.raises(ValueError, match=r"divisible by 4.*width 10"):
        conv2d_column_groups(x, k, [[1, 1], [1, 1]])
    with pytest.raises(ValueError, match=r"width-preserving.*kernel width 3"):
        conv2d_column_groups(tf.zeros([1, 4, 8, 2]), k, [[1, 1], [0, 0]])


@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("kernel,pads", [((3, 3), [[1, 1], [1, 1]]), ((1, 1), [[0, 0], [0, 0]]),
                                         ((7, 7), [[3, 3], [3, 3]]), ((2, 3), [[0, 1], [1, 1]]),
                                         ((3, 4), [[0, 0], [1, 2]]), ((3, 3), [[0, 0], [0, 0]]),
                                         ((5, 3), [[4, 0], [0, 2]])])
@pytest.mark.parametrize("batch,c_in,c_out", [(1, 1, 1), (2, 3, 4), (3, 8, 2)])
def test_forward_gradients_equal_tensorflows(kernel, pads, batch, c_in, c_out, jit):
    """The output and both gradients of conv2d_forward_gradients are tf.nn.conv2d's, for odd
    and even kernels, uneven and one-sided pads, batch 1 (where the kernel gradient's "valid"
    convolution has one input channel) and under XLA."""
    x = tf.random.stateless_normal([batch, 6, 9, c_in], seed=[batch, c_in])
    k = tf.random.stateless_normal([*kernel, c_in, c_out], seed=[c_out, 7])
    out_shape = [batch, 6 + sum(pads[0]) - kernel[0] + 1, 9 + sum(pads[1]) - kernel[1] + 1, c_out]
    g = tf.random.stateless_normal(out_shape, seed=[6, 6])

    def run(conv):
        @tf.function(jit_compile=jit)
        def f(x, k):
            with tf.GradientTape() as tape:
                tape.watch([x, k])
                y = conv(x, k)
                loss = tf.reduce_sum(y * g)
            return [y, *tape.gradient(loss, [x, k])]
        return [t.numpy() for t in f(x, k)]

    ref = run(lambda x, k: tf.nn.conv2d(x, k, 1, [[0, 0], *pads, [0, 0]]))
    new = run(lambda x, k: conv2d_forward_gradients(x, k, pads))
    for a, b, name in zip(new, ref, ("output", "input gradient", "kernel gradient")):
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * np.abs(b).max(), err_msg=name)
