"""A/B in one process, steps alternating: the cpu preset's XLA-compiled training step with the
decoder's transposed convolutions (``Deconv2D``) in TensorFlow's transposed form, which
``formulation="auto"`` picked before wherever TensorFlow's oneDNN ops are on, against their
forward-convolution form (``model.deconv_formulation: forward``), and the forward form with the
stride-1 convolutions' gradients also as forward convolutions (``model.conv_gradients:
forward``; the preset says ``tensorflow``). Each in float32 and mixed_bfloat16, same seed,
the bench's random batch.

    python results/xla_deconv/ab_xla_deconv.py --json results/xla_deconv/ab_<cpu>.json
"""
from __future__ import annotations

from st_monodepth.bench.ab import precision_ab_main, train_step_call
from st_monodepth.config import Config
from st_monodepth.layers import set_conv_gradients, set_deconv_formulation

VARIANTS = {"transpose": ("transpose", "tensorflow"),
            "forward": ("forward", "tensorflow"),
            "forward, forward gradients": ("forward", "forward")}


def build(precision: str, variant: tuple[str, str]):
    formulation, gradients = variant

    def prepare(model):
        set_deconv_formulation(model, formulation)
        set_conv_gradients(model, gradients)
    return train_step_call(Config.load("cpu").override([f"train.precision={precision}"]), prepare)


def main(argv=None) -> int:
    return precision_ab_main(argv, __doc__, VARIANTS, build)


if __name__ == "__main__":
    raise SystemExit(main())
