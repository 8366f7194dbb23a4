"""Synthetic KITTI-format stereo video, the project's embedded default dataset: what it
renders, the file layout and the conventions are in docs/synthetic.md. Names with a leading
underscore are shared between this package's modules only."""
from .config import (KITTI_BASELINE_M, KITTI_CX, KITTI_CY, KITTI_FOCAL, KITTI_SIZE, PROFILES, SyntheticConfig,
                     drive_name, drive_splits, kitti_intrinsics, resolve_config)
from .raycast import LIDAR_ELEVATIONS_DEG, LIDAR_MAX_RANGE_M, LIDAR_MIN_RANGE_M
from .render import render_frame
from .rig import CAM2_OFFSET_M, GREY_BASELINE_M, Rig, make_rig
from .rotations import relative_rotation_rates
from .scene import Scene, build_scene
from .trajectory import LANE_OFFSET_M, MIN_TURN_RADIUS_M, Trajectory, simulate_trajectory
from .writer import DEPTH_PNG_SCALE, generate

__all__ = [
    "SyntheticConfig", "PROFILES", "generate", "resolve_config", "make_rig", "Rig",
    "simulate_trajectory", "Trajectory", "build_scene", "Scene", "render_frame",
    "relative_rotation_rates", "DEPTH_PNG_SCALE",
]
