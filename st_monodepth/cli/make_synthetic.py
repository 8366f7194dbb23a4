"""Render the synthetic KITTI-format stereo-video dataset (the project's default data).

    st-make-synthetic --out data/synthetic                 # defaults
    st-make-synthetic --out /tmp/s --drives 4 --frames 60 --height 64 --width 208
    st-make-synthetic --out /tmp/h --profile handheld --pitch-amp 0.15

Writes DIR/raw (KITTI raw layout, calibration, Velodyne scans), DIR/gt (dense camera-2 depth
as uint16 PNG metres*256 and camera-2 poses), DIR/odometry (test drives re-exported in the
odometry layout), DIR/splits and DIR/meta.json. See docs/synthetic.md for the
conventions. Everything except meta.json's "timing" is byte-identical for the same options.
"""
from __future__ import annotations

import argparse
import json

from . import run_main

from st_monodepth.data.synthetic import PROFILES, SyntheticConfig, generate


def build_parser() -> argparse.ArgumentParser:
    d = SyntheticConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (new, empty, or a previous synthetic dataset)")
    g = p.add_argument_group("dataset")
    g.add_argument("--drives", type=int, default=d.drives, help="number of drives in total")
    g.add_argument("--frames", type=int, default=d.frames, help="frames per drive")
    g.add_argument("--test-drives", type=int, default=d.test_drives, help="last drives held out for test")
    g.add_argument("--val-drives", type=int, default=d.val_drives, help="drives before them for validation")
    g.add_argument("--odometry-sequences", type=int, default=None,
                   help="test drives re-exported in the odometry layout (default: all test drives)")
    g.add_argument("--test-stride", type=int, default=d.test_stride, help="every n-th test frame in test_files.txt")
    g.add_argument("--seed", type=int, default=d.seed)
    g.add_argument("--date", default=d.date, help="recording date folder, YYYY_MM_DD")
    g = p.add_argument_group("camera (pixels at the output resolution; default: KITTI scaled)")
    g.add_argument("--height", type=int, default=d.height)
    g.add_argument("--width", type=int, default=d.width)
    g.add_argument("--fx", type=float, default=None)
    g.add_argument("--fy", type=float, default=None)
    g.add_argument("--cx", type=float, default=None)
    g.add_argument("--cy", type=float, default=None)
    g.add_argument("--baseline", type=float, default=d.baseline, help="stereo baseline, metres")
    g.add_argument("--supersample", type=int, default=d.supersample, choices=(1, 2, 3),
                   help="rays per pixel and axis (2: tent filter on a 2x grid with the pixel centres)")
    g = p.add_argument_group("motion (default: the profile's values)")
    g.add_argument("--profile", default=d.profile, choices=sorted(PROFILES),
                   help="drive: vehicle, turns up to --yaw-rate; handheld: walking, strong pitch/roll")
    g.add_argument("--speed", type=float, default=None, help="m/s")
    g.add_argument("--yaw-rate", type=float, default=None, help="peak yaw change between frames, rad/frame")
    g.add_argument("--pitch-amp", type=float, default=None, help="pitch oscillation amplitude, rad")
    g.add_argument("--roll-amp", type=float, default=None, help="roll oscillation amplitude, rad")
    g.add_argument("--speed-variation", type=float, default=d.speed_variation,
                   help="relative amplitude of slow speed changes independent of the turns "
                        "(0 = steady speed, slower only in turns)")
    g.add_argument("--turn-slowdown", type=float, default=d.turn_slowdown,
                   help="drive profile: how much slower at a turn's peak, a fraction of --speed")
    g.add_argument("--fps", type=float, default=d.fps, help="frames per second")
    g.add_argument("--lighting-jitter", type=float, default=d.lighting_jitter,
                   help="std of the per-frame log exposure gain (0 = constant lighting)")
    g = p.add_argument_group("lidar and output")
    g.add_argument("--velodyne", default=d.velodyne, choices=("all", "test", "none"),
                   help="drives that get Velodyne scans")
    g.add_argument("--lidar-hfov", type=float, default=d.lidar_hfov_deg, help="scan azimuth range, degrees")
    g.add_argument("--lidar-azimuth-res", type=float, default=d.lidar_azimuth_res_deg, help="degrees")
    g.add_argument("--png-compression", type=int, default=d.png_compression, help="zlib level 0-9")
    g.add_argument("--workers", type=int, default=d.workers, help="processes rendering drives in parallel")
    g.add_argument("--quiet", action="store_true", help="print only the final summary line")
    return p


def config_from_args(a: argparse.Namespace) -> SyntheticConfig:
    return SyntheticConfig(
        drives=a.drives, frames=a.frames, height=a.height, width=a.width, fx=a.fx, fy=a.fy, cx=a.cx,
        cy=a.cy, baseline=a.baseline, seed=a.seed, date=a.date, test_drives=a.test_drives,
        val_drives=a.val_drives, odometry_sequences=a.odometry_sequences, profile=a.profile,
        speed=a.speed, yaw_rate=a.yaw_rate, pitch_amp=a.pitch_amp, roll_amp=a.roll_amp,
        speed_variation=a.speed_variation, turn_slowdown=a.turn_slowdown, fps=a.fps,
        lighting_jitter=a.lighting_jitter, supersample=a.supersample, velodyne=a.velodyne,
        lidar_hfov_deg=a.lidar_hfov, lidar_azimuth_res_deg=a.lidar_azimuth_res, test_stride=a.test_stride,
        workers=a.workers, png_compression=a.png_compression)


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    meta = generate(a.out, config_from_args(a), log=None if a.quiet else print)
    t = meta["timing"]
    intr = meta["intrinsics"]
    print(json.dumps(dict(
        out=a.out, date=meta["date"], drives=len(meta["drives"]), frames=t["frames"],
        splits=meta["splits"], odometry=meta["odometry"],
        intrinsics=[round(intr[k], 4) for k in ("fx", "fy", "cx", "cy")], baseline_m=meta["baseline_m"],
        seconds=round(t["seconds"], 2), frames_per_second=round(t["frames_per_second"], 2),
        render_frames_per_second=round(t["render_frames_per_second"], 2))))
    return 0


if __name__ == "__main__":
    run_main(main)
