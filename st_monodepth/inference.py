"""Running an exported model on a user's video, image folder or single image.

Reads frames with OpenCV, predicts per-frame metric depth and per-pair motion and intrinsics,
chains the motion into a trajectory and writes everything a user needs to inspect or
evaluate it (``tools/infer.py`` is the command line). The model may be any export
(SavedModel, LiteRT, ONNX; ``predictors.open_model``); only the SavedModel needs TensorFlow.
A single image gets its depth, preview and the learned intrinsics; motion needs two frames.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from . import evaluation
from .config import INTRINSICS_NAMES
from .errors import InputError
from .observability import unknown_observability
from .predictors import ModelError, open_model
from .rundir import atomic_write_text, staged_file

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".m4v")


@dataclass
class FrameSource:
    """Frames of a video file or a folder of images, in order, as RGB uint8."""
    path: Path
    fps: float
    count: int
    kind: str  # "video", "folder" or "image"

    @classmethod
    def open(cls, path: str | os.PathLike, fps: float | None = None) -> "FrameSource":
        path = Path(path)
        if not path.exists():
            raise InputError(f"input {path} does not exist")
        if path.is_dir():
            files = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS)
            if not files:
                raise InputError(f"folder {path} holds no images ({', '.join(IMAGE_EXTENSIONS)})")
            src = cls(path, fps or 10.0, len(files), "folder")
            src._files = files
            return src
        if path.suffix.lower() in IMAGE_EXTENSIONS:
            src = cls(path, fps or 10.0, 1, "image")
            src._files = [path]
            return src
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(f"{path} is not a video OpenCV can open")
        ok, _ = cap.read()
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        video_fps = cap.get(cv2.CAP_PROP_FPS)
        cap.release()
        if not ok:
            raise InputError(f"{path}: no frame could be decoded")
        return cls(path, fps or (video_fps if video_fps and video_fps > 0 else 10.0), n, "video")

    def frame_name(self, i: int) -> str:
        """Frame ``i`` as a user finds it: its file, or the video and the index."""
        return str(self._files[i]) if self.kind in ("folder", "image") else f"{self.path} frame {i}"

    def frames(self) -> Iterator[np.ndarray]:
        if self.kind in ("folder", "image"):
            for f in self._files:
                img = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if img is None:
                    raise InputError(f"cannot read image {f}")
                yield cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = 0
            while True:
                ok, img = cap.read()
                if not ok:
                    # The container's frame count tells an undecodable frame from the end.
                    if 0 < i < self.count - 1:
                        raise InputError(f"{self.path}: frame {i} of {self.count} cannot be "
                                         f"decoded; the outputs of frames 0-{i - 1} are written")
                    break
                i += 1
                yield cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()


def write_image(path: Path, image: np.ndarray) -> None:
    """Encode in memory, then write through a rename: a failed or killed run leaves whole
    files only (OpenCV's imwrite would leave a truncated one behind)."""
    ok, blob = cv2.imencode(path.suffix, image)
    if not ok:
        raise OSError(f"could not encode {path}")
    with staged_file(path) as tmp:
        tmp.write_bytes(blob.tobytes())


def save_depth_png(path: Path, depth_m: np.ndarray) -> None:
    """KITTI convention: uint16 PNG of metres x 256, 0 = no value."""
    d = np.clip(np.nan_to_num(depth_m, nan=0.0, posinf=0.0) * 256.0, 0, 65535).astype(np.uint16)
    write_image(path, d)


def colorize_disparity(disp: np.ndarray) -> np.ndarray:
    """A magma-coloured preview (near = bright), RGB uint8."""
    import matplotlib
    v = disp / max(float(np.percentile(disp, 95)), 1e-6)
    return (matplotlib.colormaps["magma"](np.clip(v, 0, 1))[..., :3] * 255).astype(np.uint8)


def plot_trajectory(path: Path, poses: np.ndarray, title: str = "") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot(poses[:, 0, 3], poses[:, 2, 3], "-", lw=1.5)
    ax.plot(poses[0, 0, 3], poses[0, 2, 3], "go", label="start")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title or "estimated trajectory (camera 1 frame)")
    ax.legend()
    fig.tight_layout()
    with staged_file(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def run_inference(model_dir: str | os.PathLike, input_path: str | os.PathLike,
                  out_dir: str | os.PathLike, fps: float | None = None,
                  max_frames: int | None = None, num_threads: int | None = None) -> dict:
    """Depth for every frame, motion and intrinsics for every consecutive pair.

    ``model_dir``: any export (SavedModel dir, ``.tflite`` file or dir, ``.onnx`` file or
    dir). A single image (or a one-frame input) writes depth, preview and ``intrinsics.json``
    with the learned intrinsics at its size, and no trajectory: motion needs two frames.
    """
    src = FrameSource.open(input_path, fps)
    try:
        model = open_model(model_dir, num_threads=num_threads)
    except ModelError as e:
        raise InputError(str(e)) from e
    out = Path(out_dir)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    (out / "preview").mkdir(parents=True, exist_ok=True)
    rel, intrinsics, prev = [], [], None
    n = 0
    for i, frame in enumerate(src.frames()):
        if max_frames is not None and i >= max_frames:
            break
        if prev is not None and frame.shape != prev.shape:
            raise InputError(f"{src.frame_name(i)} has size {frame.shape[1]}x{frame.shape[0]}, "
                             f"the previous frame {prev.shape[1]}x{prev.shape[0]}; the outputs "
                             f"of frames 0-{i - 1} are written")
        d = model.depth(frame)
        save_depth_png(out / "depth" / f"{i:06d}.png", d["depth"])
        prev_rgb = colorize_disparity(d["disparity"])
        write_image(out / "preview" / f"{i:06d}.jpg",
                    cv2.cvtColor(np.concatenate([frame, prev_rgb], axis=0), cv2.COLOR_RGB2BGR))
        if prev is not None and model.has_motion:
            m = model.motion(frame, prev)
            rel.append(np.asarray(m["T_t_prime_to_t"], np.float64))
            intrinsics.append([float(v) for v in m["intrinsics"]])
        prev = frame
        n += 1
    if n == 0:
        raise InputError(f"{input_path}: no frames read")
    h, w = prev.shape[:2]
    summary = {"input": str(input_path), "model": str(model_dir), "model_format": model.format,
               "frames": n, "fps": src.fps, "width": w, "height": h,
               "intrinsics_units": f"pixels of the input size {w}x{h}",
               "depth_png": "depth/NNNNNN.png: uint16, metres x 256"}
    if n == 1 or not model.has_motion:
        # No pair to run the motion network on: report the learned intrinsics instead.
        k = model.intrinsics_at(h, w).tolist()
        summary.update({
            "motion": ("skipped: motion needs two frames" if n == 1
                       else f"skipped: {model_dir} has no motion network"),
            "intrinsics_mean": dict(zip(INTRINSICS_NAMES, k)),
            "intrinsics_source": "learned (the training run's mean), scaled to the input size",
            "intrinsics_per_pair": []})
    else:
        poses = evaluation.chain_relative_poses(np.stack(rel))
        with staged_file(out / "trajectory_kitti.txt") as tmp:
            evaluation.write_kitti_poses(tmp, poses)
        with staged_file(out / "trajectory_tum.txt") as tmp:
            evaluation.write_tum_trajectory(tmp, poses, np.arange(n) / src.fps)
        plot_trajectory(out / "trajectory.png", poses)
        mean = np.mean(intrinsics, axis=0).tolist()
        summary.update({
            "intrinsics_mean": dict(zip(INTRINSICS_NAMES, mean)),
            "intrinsics_source": "the motion network, mean over consecutive pairs",
            "intrinsics_per_pair": [dict(zip(INTRINSICS_NAMES, k)) for k in intrinsics],
            "trajectory": {"kitti": "trajectory_kitti.txt", "tum": "trajectory_tum.txt",
                           "convention": "camera-to-world poses, world = first camera"}})
    head = model.meta.get("intrinsics_head", "fc")
    summary["intrinsics_head"] = head
    if head == "per_sequence":
        # infer has no drive date: the default K is the one rule for unknown footage.
        summary["intrinsics_source"] += ("; a per_sequence model without a date gives its "
                                         "default K, the mean of its per-date K "
                                         "(intrinsics_per_calibration in its metadata)")
    obs = model.meta.get("observability") or unknown_observability(
        model.meta.get("intrinsics_mode", "learned"))
    summary["observability"] = obs
    # Metric depth is B fx / d: say so where the scale rests on an fx the footage left open.
    summary["metric_scale_warning"] = obs.get("warning")
    summary["motion_warning"] = obs.get("motion_warning")
    summary["intrinsics_warning"] = obs.get("intrinsics_warning")
    atomic_write_text(out / "intrinsics.json", json.dumps(summary, indent=2))
    return summary
