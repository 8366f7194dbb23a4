"""Figures the experiment scripts share beyond the evaluation protocols: Table I's Train Set
Mean baseline on our data and Table III's intrinsics on a synthetic dataset's test drives."""
from __future__ import annotations

import os
from pathlib import Path

from ..config import INTRINSICS_NAMES


def train_mean_row(dataset_root: str | os.PathLike, train_entries, test_entries,
                   max_images: int | None = 200) -> dict:
    """Table I's "Train Set Mean" baseline on our data: the mean training GT depth predicted
    for every pixel of every test image, scored against the test Velodyne GT.

    ``dataset_root``: a synthetic dataset folder (``raw/``, ``gt/``, ``meta.json``) or a
    KITTI raw root. When the training lines have Velodyne scans this is exactly
    ``protocols.train_mean_depth``. The synthetic default writes scans for the test drives
    only; then the mean is taken over the dense synthetic GT (``gt/DRIVE/depth``) of the
    same (up to ``max_images``, same random sample) training frames, with the same crop and
    depth range. The result's ``gt_source`` says which was used.
    """
    import numpy as np
    from .. import evaluation
    from ..evaluation import protocols
    from ..data import kitti
    from ..data.synthetic import DEPTH_PNG_SCALE
    root = Path(dataset_root)
    synthetic = (root / "meta.json").is_file() and (root / "raw").is_dir()
    raw = root / "raw" if synthetic else root
    train_entries, test_entries = list(train_entries), list(test_entries)
    if not train_entries or not test_entries:
        raise ValueError("the Train Set Mean needs training and test lines")
    e0 = train_entries[0]
    if kitti.velodyne_path(raw, e0.date, e0.drive, e0.frame).is_file():
        r = protocols.train_mean_depth(raw, train_entries, test_entries,
                                       max_train_images=max_images)
        r["gt_source"] = (f"mean of the training-set Velodyne GT ({r['n_train_images']} maps, "
                          "pooled over valid pixels in the Garg crop)")
        return r
    if not synthetic:
        raise FileNotFoundError(f"no Velodyne scan for training line {e0}; the Train Set Mean "
                                "needs training-set GT")
    entries = train_entries
    if max_images and len(entries) > max_images:
        # The same sample as protocols.train_mean_depth draws.
        idx = np.random.default_rng(0).choice(len(entries), max_images, replace=False)
        entries = [entries[i] for i in sorted(idx)]
    import cv2
    maps = []
    for e in entries:
        path = root / "gt" / e.drive / "depth" / f"{e.frame:010d}.png"
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise FileNotFoundError(f"{path}: the training drives have neither Velodyne scans "
                                    "nor dense GT")
        maps.append(d.astype(np.float32) / DEPTH_PNG_SCALE)
    mean = float(evaluation.train_mean_baseline(maps))
    gts = [kitti.gt_depth(raw, e) for e in test_entries]
    r = protocols.score_depth(gts, [np.full(g.shape, mean, np.float32) for g in gts])
    r.update(train_mean_m=mean, n_train_images=len(entries),
             gt_source=(f"mean of the dense synthetic GT of {len(entries)} training frames "
                        "(Garg crop, (0.001, 80) m; the training drives have no Velodyne "
                        "scans), scored against the test Velodyne GT"))
    return r


def intrinsics_on_test_drives(dataset_root: Path, predictor, meta: dict, test_entries) -> dict:
    """Table III figures of a synthetic dataset's test drives: per drive, the learned
    intrinsics (mean over its (t, t-1) pairs) against the truth with eq. 9's bound from the
    drive's ground-truth rotations; and ``mean``: per parameter, the drive average of
    ``learned``, ``gt``, ``rel_error``, ``bound_px`` and ``relative_bound``, and the least
    determined of the drives' verdicts (:mod:`st_monodepth.observability`).
    """
    import numpy as np
    from .. import evaluation, observability
    from ..evaluation import protocols
    from ..data import kitti
    dataset_root = Path(dataset_root)
    per_drive = {}
    for drive in sorted({e.drive for e in test_entries}):
        entries = [e for e in test_entries if e.drive == drive]
        rel = evaluation.relative_poses_from_absolute(
            kitti.read_poses(dataset_root / "gt" / drive / "poses.txt"))
        per_drive[drive] = protocols.evaluate_intrinsics(predictor, meta, dataset_root / "raw",
                                                         entries, gt_rotations=rel[:, :3, :3])
    mean = {}
    for k in INTRINSICS_NAMES:
        vals = [r[k] for r in per_drive.values()]
        mean[k] = {q: float(np.mean([v[q] for v in vals]))
                   for q in ("learned", "gt", "rel_error", "bound_px", "relative_bound")}
        mean[k]["verdict"] = observability.weakest([v["verdict"] for v in vals])
    return {"per_drive": per_drive, "mean": mean}
