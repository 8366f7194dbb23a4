"""The training input pipeline's throughput, and a full-size fake KITTI root to measure it on."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from .timing import dataset_throughput


def write_fake_root(root: Path, frames: int = 40, width: int = 1242, height: int = 375,
                    seed: int = 0) -> Path:
    """A one-drive KITTI raw root of ``frames`` full-size stereo pairs; returns its split."""
    import cv2
    import numpy as np
    date, drive = "2011_09_26", "2011_09_26_drive_0001_sync"
    rng = np.random.default_rng(seed)
    # Multi-scale smooth noise plus a little pixel noise compresses like a real frame
    # (~1 MB PNG, ~10 ms decode at 1242x375).
    big_w = width + 8 * frames + 64
    tex = np.zeros((height, big_w, 3), np.float32)
    for cell, amp in ((8, 60.0), (32, 40.0), (128, 30.0)):
        n = rng.normal(0, 1, (height // cell + 2, big_w // cell + 2, 3)).astype(np.float32)
        tex += amp * cv2.resize(n, (big_w, height), interpolation=cv2.INTER_CUBIC)
    tex = np.clip(110 + tex + rng.normal(0, 4, tex.shape), 0, 255).astype(np.uint8)
    d = root / date
    d.mkdir(parents=True, exist_ok=True)
    fx, cx, cy = 721.5377, 609.5593, 172.854

    def p(tx):
        return f"{fx:e} 0.000000e+00 {cx:e} {tx:e} 0.000000e+00 {fx:e} {cy:e} 0.000000e+00 " \
               "0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00"
    eye = "1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 " \
          "0.000000e+00 0.000000e+00 1.000000e+00"
    (d / "calib_cam_to_cam.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: {width:e} {height:e}\nR_rect_00: {eye}\n"
        f"P_rect_02: {p(44.85728)}\nS_rect_03: {width:e} {height:e}\nP_rect_03: {p(-339.5242)}\n")
    (d / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {eye}\nT: 0.000000e+00 0.000000e+00 -2.700000e-01\n")
    for cam, shift in ((2, 32), (3, 0)):      # right view = left shifted: a 32 px disparity
        out = d / drive / f"image_{cam:02d}" / "data"
        out.mkdir(parents=True, exist_ok=True)
        for i in range(frames):
            x = 8 * i + shift
            cv2.imwrite(str(out / f"{i:010d}.png"), tex[:, x:x + width])
    split = root / "bench_split.txt"
    split.write_text("".join(f"{date}/{drive} {i:010d} l\n" for i in range(1, frames - 1)))
    return split


def pipeline_throughput(dataset, data_cfg, batch: int, batches: int, warmup: int = 2,
                        cache_dir: str | Path | None = None) -> dict:
    """Samples/s of the training pipeline (shuffle, augmentation) over ``dataset`` (a
    ``kitti.RawDataset``) from its PNGs (``png``) and, with ``cache_dir``, from the resized
    uint8 cache built there first (``cache_build_s``, timed apart; ``cached``)."""
    from ..data.pipeline import make_dataset, make_preprocessed_cache
    cfg = dataclasses.replace(data_cfg, cache="")
    out = {"png": dataset_throughput(make_dataset(dataset, cfg, batch), batches, warmup, batch)}
    if cache_dir is not None:
        t0 = time.perf_counter()
        make_preprocessed_cache(dataset, cfg, cache_dir)
        out["cache_build_s"] = round(time.perf_counter() - t0, 2)
        cfg = dataclasses.replace(cfg, cache=str(cache_dir))
        out["cached"] = dataset_throughput(make_dataset(dataset, cfg, batch), batches, warmup,
                                           batch)
    return out
