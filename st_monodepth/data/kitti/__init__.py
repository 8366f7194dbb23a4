"""Readers for the KITTI raw and odometry datasets, in their exact published formats.

numpy and OpenCV only (no TensorFlow), so evaluation scripts and data tools can use these
without importing TF. Layout of a raw root (as the official archives unpack)::

    ROOT/2011_09_26/calib_cam_to_cam.txt, calib_velo_to_cam.txt
    ROOT/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.png   (left colour)
    ROOT/2011_09_26/2011_09_26_drive_0001_sync/image_03/data/0000000000.png   (right colour)
    ROOT/2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000000.bin

and of an odometry root::

    ROOT/sequences/00/calib.txt, times.txt, image_2/000000.png, image_3/000000.png
    ROOT/poses/00.txt

Every bad input raises a specific subclass of :class:`KittiDataError` whose message names the
file (and key or line) at fault; missing files are also ``FileNotFoundError`` and malformed
content is also ``ValueError``, so command-line front ends can report them in one line.
"""
from __future__ import annotations

from .errors import (CalibrationKeyError, ImageReadError, ImageSizeMismatchError, KittiDataError,
                     KittiFileNotFoundError, KittiFormatError, SplitFormatError)
from .calibration import CAM_TO_CAM, VELO_TO_CAM, RawCalibration, load_raw_calibration, read_calib_file
from .splits import SplitEntry, read_split
from .files import (IMAGE_EXTS, gt_depth, image_path, probe_image,
                    read_image, read_velodyne, velodyne_path, velodyne_to_depth)
from .raw import RawDataset, RawSample
from .odometry import (OdometrySequence, read_poses, rotation_to_quaternion, write_poses_kitti,
                       write_poses_tum)
from .timestamps import read_timestamps

__all__ = [
    "KittiDataError", "KittiFileNotFoundError", "KittiFormatError", "CalibrationKeyError",
    "SplitFormatError", "ImageReadError", "ImageSizeMismatchError",
    "read_calib_file", "RawCalibration", "load_raw_calibration",
    "SplitEntry", "read_split", "image_path", "velodyne_path", "read_image", "probe_image",
    "read_velodyne", "velodyne_to_depth", "gt_depth",
    "RawSample", "RawDataset",
    "OdometrySequence", "read_poses", "write_poses_kitti", "write_poses_tum",
    "rotation_to_quaternion", "read_timestamps", "CAM_TO_CAM", "VELO_TO_CAM", "IMAGE_EXTS",
]
