"""Writing a dataset: drives, calibration, splits, the odometry layout and meta.json."""
from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from .config import SyntheticConfig, drive_name, drive_splits, resolve_config
from .raycast import _PinholeGrid, _SphericalGrid
from .render import _Sensors, render_frame
from .rig import CAM2_OFFSET_M, _calib_time, make_rig
from .rotations import _log_rotation, relative_rotation_rates
from .scene import build_scene
from .trajectory import _stamp_text, simulate_trajectory

DEPTH_PNG_SCALE = 256.0     # GT depth PNG value = round(z * 256); 0 = no depth (sky, > 255 m)
_MANAGED = ("raw", "gt", "odometry", "splits", "meta.json")
# meta.json's "generator": the package name, which is what the one-module generator wrote,
# so datasets written before it became a package are still recognised (and replaced).
_GENERATOR = __package__


def _write_png(path: Path, img: np.ndarray, level: int) -> None:
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        # Textured renders have no long repeats for LZ77 to find: Huffman-only coding gives
        # the same size at about half the encoding time.
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    if not cv2.imwrite(str(path), img, params):
        raise OSError(f"could not write {path}")


def _poses_text(poses: np.ndarray) -> str:
    rows = np.asarray(poses)[:, :3, :].reshape(len(poses), 12)
    return "".join(" ".join(f"{v + 0.0:e}" for v in r) + "\n" for r in rows)


def _motion_summary(poses: np.ndarray, fps: float) -> dict:
    rates = relative_rotation_rates(poses)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    r = poses[:, :3, :3]
    # Pitch / roll of each camera w.r.t. the first one (small-angle decomposition).
    rel = _log_rotation(np.einsum("ji,njk->nik", r[0], r))
    out = dict(path_length_m=float(steps.sum()), mean_speed_mps=float(steps.mean() * fps) if len(steps) else 0.0)
    for i, name in enumerate(("pitch", "yaw", "roll")):
        a = np.abs(rates[:, i]) if len(rates) else np.zeros(1)
        out[f"max_{name}_rate_rad_per_frame"] = float(a.max())
        out[f"rms_{name}_rate_rad_per_frame"] = float(np.sqrt((a ** 2).mean()))
    out["pitch_range_rad"] = float(np.ptp(rel[:, 0]))
    out["roll_range_rad"] = float(np.ptp(rel[:, 2]))
    return out


def _render_drive(job: dict) -> dict:
    """Render and write one drive (runs in a worker process when ``workers > 1``)."""
    cfg: SyntheticConfig = job["cfg"]
    prev_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)            # one core per drive; parallelism comes from --workers
    try:
        t_start = time.perf_counter()
        index, name, split = job["index"], job["name"], job["split"]
        out, date = Path(job["out"]), cfg.date
        rng = np.random.default_rng([cfg.seed, 0x44524956, index])
        rig = make_rig(cfg)
        traj = simulate_trajectory(cfg, cfg.frames, rng)
        t0 = time.perf_counter()
        scene = build_scene(traj, cfg, rng)
        t_scene = time.perf_counter() - t0
        with_lidar = cfg.velodyne == "all" or (cfg.velodyne == "test" and split == "test")
        sensors = _Sensors(rig, _PinholeGrid(rig.K, cfg.width, cfg.height, cfg.supersample),
                           _SphericalGrid(cfg.lidar_hfov_deg, cfg.lidar_azimuth_res_deg) if with_lidar else None)
        ddir = out / "raw" / date / name
        gdir = out / "gt" / name
        dirs = [ddir / "image_02" / "data", ddir / "image_03" / "data", gdir / "depth"]
        if with_lidar:
            dirs.append(ddir / "velodyne_points" / "data")
        for d in dirs:
            d.mkdir(parents=True, exist_ok=True)
        gains = np.exp(rng.normal(0.0, cfg.lighting_jitter, cfg.frames)) if cfg.lighting_jitter > 0 \
            else np.ones(cfg.frames)
        t0 = time.perf_counter()
        n_points = 0
        for k in range(cfg.frames):
            left, right, depth, pts = render_frame(scene, sensors, traj, k, gains[k], with_lidar)
            fn = f"{k:010d}"
            _write_png(ddir / "image_02" / "data" / f"{fn}.png", left, cfg.png_compression)
            _write_png(ddir / "image_03" / "data" / f"{fn}.png", right, cfg.png_compression)
            d16 = np.round(depth * DEPTH_PNG_SCALE)
            d16 = np.where((d16 > 0) & (d16 <= 65535), d16, 0).astype(np.uint16)
            _write_png(gdir / "depth" / f"{fn}.png", d16, cfg.png_compression)
            if pts is not None:
                pts.astype("<f4").tofile(ddir / "velodyne_points" / "data" / f"{fn}.bin")
                n_points += len(pts)
        t_render = time.perf_counter() - t0
        stamps = _stamp_text(traj.stamps_ns)
        for cam in ("image_02", "image_03"):
            (ddir / cam / "timestamps.txt").write_text(stamps)
        if with_lidar:
            # The simulated scan is instantaneous at the camera trigger; start/end bracket it
            # by half a revolution (10 Hz spin) as KITTI's files do.
            half = int(0.5e9 / 10)
            (ddir / "velodyne_points" / "timestamps.txt").write_text(stamps)
            (ddir / "velodyne_points" / "timestamps_start.txt").write_text(_stamp_text(traj.stamps_ns - half))
            (ddir / "velodyne_points" / "timestamps_end.txt").write_text(_stamp_text(traj.stamps_ns + half))
        poses2 = traj.relative_poses(rig, 2)
        (gdir / "poses.txt").write_text(_poses_text(poses2))
        summary = dict(
            name=name, split=split, frames=cfg.frames, velodyne=with_lidar,
            intrinsics=dict(fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy), baseline_m=cfg.baseline,
            path_yaw_rate_rad_per_frame=traj.yaw_rate_path,
            duration_s=float(traj.times[-1]), objects=scene.n_objects, faces=int(len(scene.la)),
            atlas_texels=int(scene.atlas.packed.shape[0] * scene.atlas.packed.shape[1]),
            mean_lidar_points=float(n_points / cfg.frames) if with_lidar else 0.0,
            **_motion_summary(poses2, cfg.fps),
        )
        timing = dict(seconds=time.perf_counter() - t_start, scene_seconds=t_scene, render_seconds=t_render,
                      frames_per_second=cfg.frames / max(t_render, 1e-9))
        return dict(summary=summary, timing=timing, times=traj.times.tolist(),
                    poses0=traj.relative_poses(rig, 0).tolist())
    finally:
        cv2.setNumThreads(prev_threads)


def _prepare_out(out: Path) -> None:
    """Create ``out``; a previous output of this generator there is replaced, anything else
    refused (never delete files we did not write)."""
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        meta = out / "meta.json"
        ok = False
        if meta.is_file():
            try:
                ok = json.loads(meta.read_text()).get("generator") == _GENERATOR
            except (OSError, ValueError):
                ok = False
        if not ok:
            raise FileExistsError(f"{out} is not empty and holds no synthetic dataset "
                                  "(meta.json); choose an empty or new folder")
        for name in _MANAGED:
            p = out / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    out.mkdir(parents=True, exist_ok=True)


def generate(out_dir: str | os.PathLike, cfg: SyntheticConfig | None = None, log=print) -> dict:
    """Render a whole dataset into ``out_dir`` (layout in docs/synthetic.md) and return
    the summary that is also written to ``out_dir/meta.json``.

    Deterministic: the same config gives byte-identical files, whatever ``workers`` is
    (except ``meta.json['timing']``, which holds the measured speed).
    """
    cfg = resolve_config(cfg or SyntheticConfig())
    out = Path(out_dir)
    _prepare_out(out)
    t_start = time.perf_counter()
    rig = make_rig(cfg)
    date_dir = out / "raw" / cfg.date
    date_dir.mkdir(parents=True, exist_ok=True)
    (date_dir / "calib_cam_to_cam.txt").write_text(rig.cam_to_cam_text(_calib_time(cfg.date, 7)))
    (date_dir / "calib_velo_to_cam.txt").write_text(rig.velo_to_cam_text(_calib_time(cfg.date, 7)))
    (date_dir / "calib_imu_to_velo.txt").write_text(rig.imu_to_velo_text(_calib_time(cfg.date, 7)))

    splits = drive_splits(cfg)
    jobs = [dict(cfg=cfg, index=i + 1, name=drive_name(cfg.date, i + 1), split=sp, out=str(out))
            for i, sp in enumerate(splits)]
    if cfg.workers > 1 and len(jobs) > 1:
        ctx = multiprocessing.get_context("spawn")   # the caller may hold TensorFlow threads
        with ctx.Pool(min(cfg.workers, len(jobs))) as pool:
            results = pool.map(_render_drive, jobs, chunksize=1)
    else:
        results = []
        for job in jobs:
            results.append(_render_drive(job))
            if log:
                r = results[-1]
                log(f"{job['name']} ({job['split']}): {cfg.frames} frames, "
                    f"{r['timing']['frames_per_second']:.1f} frames/s")

    # Splits (monodepth2 format). Train/val: only frames with both neighbours; left camera.
    sdir = out / "splits"
    sdir.mkdir(parents=True, exist_ok=True)
    lines = {"train": [], "val": [], "test": []}
    for job in jobs:
        folder = f"{cfg.date}/{job['name']}"
        if job["split"] == "test":
            frames = range(0, cfg.frames, cfg.test_stride)
        else:
            frames = range(1, cfg.frames - 1)
        lines[job["split"]] += [f"{folder} {k:010d} l" for k in frames]
    for sp, ls in lines.items():
        (sdir / f"{sp}_files.txt").write_text("".join(x + "\n" for x in ls))

    # Odometry layout: the first test drives re-exported (as KITTI odometry 00-10 are raw
    # drives), with camera-0 poses.
    odo = {}
    test_jobs = [(j, r) for j, r in zip(jobs, results) if j["split"] == "test"]
    for seq, (job, res) in enumerate(test_jobs[:cfg.odometry_sequences]):
        sq = f"{seq:02d}"
        sdir_ = out / "odometry" / "sequences" / sq
        src = out / "raw" / cfg.date / job["name"]
        for cam in (2, 3):
            (sdir_ / f"image_{cam}").mkdir(parents=True, exist_ok=True)
            for k in range(cfg.frames):
                shutil.copyfile(src / f"image_{cam:02d}" / "data" / f"{k:010d}.png",
                                sdir_ / f"image_{cam}" / f"{k:06d}.png")
        (sdir_ / "calib.txt").write_text(rig.odometry_calib_text())
        times = np.asarray(res["times"])
        (sdir_ / "times.txt").write_text("".join(f"{t - times[0] + 0.0:e}\n" for t in times))
        (out / "odometry" / "poses").mkdir(parents=True, exist_ok=True)
        (out / "odometry" / "poses" / f"{sq}.txt").write_text(_poses_text(np.asarray(res["poses0"])))
        odo[sq] = job["name"]
        for r in results:
            if r["summary"]["name"] == job["name"]:
                r["summary"]["odometry_sequence"] = sq

    seconds = time.perf_counter() - t_start
    render_s = sum(r["timing"]["render_seconds"] for r in results)
    n_frames = cfg.frames * cfg.drives
    meta = dict(
        generator=_GENERATOR, format_version=1, config=cfg.to_dict(), date=cfg.date,
        image_size=[cfg.width, cfg.height],
        intrinsics=dict(fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy), baseline_m=cfg.baseline,
        camera2_offset_m=CAM2_OFFSET_M,
        formats=dict(
            gt_depth=f"gt/DRIVE/depth/NNNNNNNNNN.png: uint16, camera-2 z in metres * {DEPTH_PNG_SCALE:g} "
                     "at pixel centres, 0 = no depth (sky or beyond 255.99 m)",
            gt_poses="gt/DRIVE/poses.txt: camera 2 -> camera 2 at frame 0, KITTI 3x4 row-major",
            odometry_poses="odometry/poses/NN.txt: camera 0 -> camera 0 at frame 0",
            velodyne="float32 x, y, z (m, x forward, y left, z up), reflectance; exact ray casts",
        ),
        drives=[r["summary"] for r in results],
        splits={k: len(v) for k, v in lines.items()}, odometry=odo,
        timing=dict(seconds=seconds, render_seconds=render_s, frames=n_frames,
                    frames_per_second=n_frames / max(seconds, 1e-9),
                    render_frames_per_second=n_frames / max(render_s, 1e-9),
                    per_drive=[dict(name=r["summary"]["name"], **r["timing"]) for r in results]),
    )
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta
