"""Training runs on a KITTI raw root, and loading a finished run's model."""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Callable, Iterable

import numpy as np
import tensorflow as tf

from ..config import Config
from ..checkpoints import restore_newest_good
from ..rundir import RunDir
from ..runtime import set_precision
from .trainer import Trainer, TrainResult, _warn


def load_trained_model(run_dir: str | os.PathLike, checkpoint: str | None = None):
    """Rebuild a run's model from ``RUN/config.yaml`` and restore its latest checkpoint.

    Returns ``(model, cfg, intrinsics)``: the learned camera (fx, fy, x0, y0) at the working
    resolution, what export stores for metric depth. That is the running mean of the
    predicted intrinsics, except for ``intrinsics_head=per_sequence``, whose learned values
    are exact: there it is their default, the K a date not in training gets
    (``model.learned_calibrations()``).

    The model computes in float32 whatever ``train.precision`` the run trained at.
    ``mixed_bfloat16`` keeps the variables in float32, so the checkpoint restores unchanged.
    Evaluation, export and inference then give the same figures on every machine, and the
    exported graphs convert: LiteRT's builtins and ONNX have no bfloat16 kernels, and
    ``auto`` picks bf16 on a machine with native bf16.
    """
    from ..model import build_model
    run = RunDir(run_dir)
    cfg = run.load_config()
    set_precision("float32")
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=cfg.train.seed)
    intrinsics_ema = tf.Variable(tf.zeros([4]), trainable=False, name="intrinsics_ema")
    ckpt = tf.train.Checkpoint(model=model, intrinsics_ema=intrinsics_ema)
    if checkpoint is not None:
        ckpt.restore(checkpoint).expect_partial()
    elif restore_newest_good(ckpt, run.checkpoints, partial=True, report=_warn) is None:
        raise FileNotFoundError(f"no checkpoint in {run.checkpoints}")
    learned = model.learned_calibrations()
    return model, cfg, intrinsics_ema.numpy() if learned is None else learned[1]


def with_calibration(cfg: Config, intrinsics_px) -> Config:
    """``cfg`` with ``model.calibration`` from the data's mean calibration ``(fx, fy, x0, y0)``
    (pixels at the working resolution) when ``model.intrinsics=calibrated`` and none is set.

    Returns a new config (the given one is not changed). KITTI's dates differ in their
    calibration by well under 1 %, so one K for the whole training set is accurate enough.
    """
    m = cfg.model
    if m.intrinsics != "calibrated" or m.calibration:
        return cfg
    w, h = float(cfg.data.width), float(cfg.data.height)
    fx, fy, x0, y0 = (float(v) for v in intrinsics_px)
    model = dataclasses.replace(m, calibration=(fx / w, fy / h, x0 / w, y0 / h))
    return dataclasses.replace(cfg, model=model)


def with_calibration_dates(cfg: Config, sample_dates: Iterable[str]) -> Config:
    """``cfg`` with ``model.calibration_dates`` = the sorted distinct drive dates of the
    training samples when ``model.intrinsics_head=per_sequence`` and none are set (sorted, so
    a resumed run maps every date to the same learned K). A given list must hold every
    training date (``ValueError`` naming the missing ones). Returns a new config."""
    m = cfg.model
    if m.intrinsics_head != "per_sequence":
        return cfg
    dates = sorted(set(sample_dates))
    if m.calibration_dates:
        missing = [d for d in dates if d not in m.calibration_dates]
        if missing:
            raise ValueError(f"model.calibration_dates {list(m.calibration_dates)} lacks the "
                             f"training date(s) {missing}: their samples would train the "
                             "default K; leave the list empty to take the training dates")
        return cfg
    return dataclasses.replace(cfg, model=dataclasses.replace(m, calibration_dates=tuple(dates)))


def batch_calibration_dates(cfg: Config) -> tuple[str, ...]:
    """What ``pipeline.make_dataset(calibration_dates=...)`` needs for ``cfg``'s model: the
    calibration list for per_sequence (batches then carry ``calibration_index``), else ()."""
    return tuple(cfg.model.calibration_dates) if cfg.model.intrinsics_head == "per_sequence" else ()


def train_on_kitti_root(cfg: Config, data_root: str | os.PathLike, split: str | os.PathLike,
                        run_dir: str | os.PathLike, val_split: str | os.PathLike | None = None,
                        resume: bool = False, epochs: float | None = None,
                        progress: bool = True, strategy: tf.distribute.Strategy | None = None,
                        log_fn: Callable[[dict], None] | None = None) -> TrainResult:
    """Train on a KITTI raw root (real, or the synthetic generator's ``DIR/raw``).

    ``epochs`` (if given) sets ``train.steps`` from the split size in a copy: ``cfg`` itself
    is never changed (the run's own ``RUN/config.yaml`` has the steps trained). Writes
    ``RUN/data_info.json`` (root, split, sample count, mean baseline, the precision
    ``train.precision`` resolved to on this machine) next to the config.
    """
    from ..data import kitti, pipeline
    train_set = kitti.RawDataset(data_root, kitti.read_split(split), cfg.data.src_offsets,
                                 skip_unreadable=cfg.data.skip_unreadable)
    if len(train_set) == 0:
        raise ValueError(f"split {split} selects no usable training samples under {data_root}")
    if epochs is not None:
        steps = max(1, int(math.ceil(epochs * len(train_set) / cfg.train.batch_size)))
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=steps))
    val_set = None
    if val_split:
        val_set = kitti.RawDataset(data_root, kitti.read_split(val_split), cfg.data.src_offsets,
                                   skip_unreadable=cfg.data.skip_unreadable)
    calibration = np.mean([s.calib.intrinsics_at(cfg.data.width, cfg.data.height)
                           for s in train_set.samples], axis=0)
    cfg = with_calibration(cfg, calibration)
    cfg = with_calibration_dates(cfg, (s.entry.date for s in train_set.samples))
    dates = batch_calibration_dates(cfg)

    def train_data(skip_batches: int, shard: pipeline.Shard = pipeline.WHOLE):
        return pipeline.make_dataset(train_set, cfg.data, cfg.train.batch_size, training=True,
                                     seed=cfg.train.seed, repeat=True, skip_batches=skip_batches,
                                     shard=shard, calibration_dates=dates)

    def val_data():
        return pipeline.make_dataset(val_set, cfg.data, cfg.train.batch_size, training=False,
                                     seed=0, repeat=False, calibration_dates=dates)

    trainer = Trainer(cfg, run_dir, train_data, val_data if val_set else None, strategy=strategy)
    info = {"data_root": str(data_root), "split": str(split), "val_split": str(val_split or ""),
            "n_train_samples": len(train_set), "n_val_samples": len(val_set) if val_set else 0,
            "baseline_m": float(np.mean([s.baseline_m for s in train_set.samples])),
            "intrinsics_gt_at_working_resolution": calibration.tolist(),
            "steps_per_epoch": int(math.ceil(len(train_set) / cfg.train.batch_size)),
            # "auto" differs between machines (bf16 only where it is native): the run keeps
            # what it trained at, since reports may be written elsewhere.
            "precision": trainer.precision,
            # Likewise whether XLA computed the step's convolutions with oneDNN.
            "xla_onednn": trainer.xla_onednn}
    if trainer.role.is_chief:
        RunDir(trainer.run_dir).write_data_info(info)
    return trainer.fit(resume=resume, progress=progress, log_fn=log_fn)
