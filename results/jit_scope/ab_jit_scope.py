"""A/B in one process, steps alternating: the cpu preset's training step with XLA compiling
the whole step (``train.jit_scope: step``, the only way before), the same with the decoder's
transposed convolutions as forward convolutions (``model.deconv_formulation: forward``,
results/xla_deconv), and XLA compiling only the loss and its gradient with respect to the
network's outputs while the network runs TensorFlow's (oneDNN's) kernels (``jit_scope:
loss``). Each in float32 and mixed_bfloat16, same seed, the bench's random batch. The
``jit_scope`` option was measured and not kept: ``git apply results/jit_scope/jit_scope.patch``
first.

    python results/jit_scope/ab_jit_scope.py --json results/jit_scope/ab_<cpu>_<date>.json
"""
from __future__ import annotations

from st_monodepth.bench.ab import precision_ab_main, train_step_call
from st_monodepth.config import Config

VARIANTS = {"step": ["train.jit_scope=step"],
            "step, forward deconv": ["train.jit_scope=step", "model.deconv_formulation=forward"],
            "loss": ["train.jit_scope=loss"]}


def build(precision: str, overrides: list[str]):
    return train_step_call(Config.load("cpu").override([f"train.precision={precision}",
                                                        *overrides]))


def main(argv=None) -> int:
    return precision_ab_main(argv, __doc__, VARIANTS, build)


if __name__ == "__main__":
    raise SystemExit(main())
