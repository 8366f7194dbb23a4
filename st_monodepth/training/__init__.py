"""Training: optimiser and schedule (``optimizers``), the distributed train step (``step``),
the trainer loop (``trainer``) and runs on a KITTI root (``runs``).

The trainer owns everything that makes a run reproducible and safe to interrupt: the resolved
config in ``RUN/config.yaml``, ``RUN/metrics.jsonl`` (one JSON object per logged step),
TensorBoard events, checkpoints (model, optimisers, step, intrinsics running mean) written
through ``tf.train.CheckpointManager``, exact resume, SIGINT/SIGTERM handling and the
non-finite guard.

Batch and learning-rate semantics under ``tf.distribute``: ``train.batch_size`` is the
*global* batch; each of the N replicas gets ``batch_size / N`` samples, computes the mean loss
over its share, and the gradients are summed and divided by N, i.e. the update is the gradient
of the mean loss over the global batch. The learning rate therefore means the same thing for
any number of replicas; scale it yourself if you scale the global batch.

Several hosts (``multiworker``, :mod:`st_monodepth.cluster`): the replicas are every device of
every worker, each worker reads its own slice of each global batch (``pipeline.Shard``), only
the chief writes the run folder (config, ``metrics.jsonl``, TensorBoard, validation, data info,
checkpoints), and every worker resumes from the chief's checkpoints.
"""
from __future__ import annotations

from ..rundir import append_jsonl, read_jsonl
from ..runtime import make_strategy, set_precision
from .optimizers import LearningRate, make_optimizers
from .runs import (batch_calibration_dates, load_trained_model, train_on_kitti_root,
                   with_calibration, with_calibration_dates)
from .step import TrainStep, make_eval_step, temporal_weight_at
from .trainer import NonFiniteLossError, Progress, Trainer, TrainResult

__all__ = ["LearningRate", "make_optimizers", "TrainStep", "make_eval_step",
           "temporal_weight_at", "NonFiniteLossError", "Progress", "Trainer", "TrainResult",
           "load_trained_model", "train_on_kitti_root", "with_calibration",
           "with_calibration_dates", "batch_calibration_dates", "make_strategy",
           "set_precision", "read_jsonl", "append_jsonl"]
