"""The learning-rate schedule and the per-group Adam optimisers of the trainer."""
from __future__ import annotations

import tensorflow as tf
import keras

from ..config import LR_SCHEDULES, TrainConfig, group_setting


@keras.saving.register_keras_serializable("st_monodepth")
class LearningRate(keras.optimizers.schedules.LearningRateSchedule):
    """Linear warm-up, then constant / exponential / step decay, times a group multiplier."""

    def __init__(self, base: float, schedule: str = "constant", decay_rate: float = 0.5,
                 decay_steps: int = 1, warmup_steps: int = 0, multiplier: float = 1.0,
                 start_step: int = 0, multiplier_steps: int = 0):
        if schedule not in LR_SCHEDULES:
            raise ValueError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {schedule!r}")
        self.base, self.schedule, self.decay_rate = float(base), schedule, float(decay_rate)
        self.decay_steps, self.warmup_steps = max(1, int(decay_steps)), int(warmup_steps)
        self.multiplier, self.start_step = float(multiplier), int(start_step)
        # > 0: the multiplier holds for the first multiplier_steps steps only, then 1.
        self.multiplier_steps = int(multiplier_steps)

    @classmethod
    def from_train_config(cls, t: TrainConfig, multiplier: float = 1.0, start_step: int = 0,
                          multiplier_steps: int = 0) -> "LearningRate":
        return cls(t.learning_rate, t.lr_schedule, t.lr_decay_rate, t.lr_decay_steps,
                   t.warmup_steps, multiplier, start_step, multiplier_steps)

    @classmethod
    def for_group(cls, t: TrainConfig, group: str) -> "LearningRate":
        """The schedule of parameter group ``group`` (train.lr_multipliers, lr_start_steps,
        lr_multiplier_steps; a group they do not name has its parent's)."""
        return cls.from_train_config(t, group_setting(t.lr_multipliers, group, 1.0),
                                     group_setting(t.lr_start_steps, group, 0),
                                     group_setting(t.lr_multiplier_steps, group, 0))

    def __call__(self, step):
        step = tf.cast(step, tf.float32)
        lr = tf.constant(self.base * self.multiplier, tf.float32)
        if self.multiplier_steps > 0:
            lr = tf.where(step < self.multiplier_steps, lr, tf.constant(self.base, tf.float32))
        if self.schedule == "exponential":
            lr = lr * tf.pow(self.decay_rate, step / self.decay_steps)
        elif self.schedule == "step":
            lr = lr * tf.pow(self.decay_rate, tf.floor(step / self.decay_steps))
        if self.warmup_steps > 0:
            lr = lr * tf.minimum(1.0, (step + 1.0) / self.warmup_steps)
        if self.start_step > 0:
            lr = lr * tf.cast(step >= self.start_step, tf.float32)
        return lr

    def get_config(self):
        return dict(base=self.base, schedule=self.schedule, decay_rate=self.decay_rate,
                    decay_steps=self.decay_steps, warmup_steps=self.warmup_steps,
                    multiplier=self.multiplier, start_step=self.start_step,
                    multiplier_steps=self.multiplier_steps)


def make_optimizers(model, t: TrainConfig) -> list[tuple[keras.optimizers.Optimizer, list]]:
    """One Adam per distinct (learning-rate schedule, beta_1) of the parameter groups.

    Adam is invariant to gradient scale, so a per-group learning rate cannot be had by scaling
    gradients; groups that share a setting share an optimiser instead. The group names were
    checked when the config loaded (``config.ParameterGroup``).
    """
    by_setting: dict[tuple[float, int, int, float], list] = {}
    groups = model.parameter_groups()
    covered = set()
    for name, variables in groups.items():
        if not variables:      # e.g. the intrinsics group of model.intrinsics=calibrated
            continue
        lr = LearningRate.for_group(t, name)
        key = (lr.multiplier, lr.start_step, lr.multiplier_steps,
               float(group_setting(t.group_beta_1, name, t.beta_1)))
        by_setting.setdefault(key, []).extend(variables)
        covered.update(id(v) for v in variables)
    rest = [v for v in model.trainable_variables if id(v) not in covered]
    if rest:
        by_setting.setdefault((1.0, 0, 0, float(t.beta_1)), []).extend(rest)
    result = []
    for (m, start, m_steps, beta_1), variables in sorted(by_setting.items()):
        if m == 0.0 and m_steps == 0:
            continue  # a frozen group
        opt = keras.optimizers.Adam(learning_rate=LearningRate.from_train_config(t, m, start,
                                                                                 m_steps),
                                    beta_1=beta_1, beta_2=t.beta_2)
        opt.build(variables)
        result.append((opt, variables))
    return result
