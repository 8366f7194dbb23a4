# The development cameras of this folder, trained exactly as experiments/intrinsics_recovery.py
# trains its check cameras (same dataset size, preset and report), so that recipes are tried
# on cameras the check never sees. Each: (fx as a fraction of W or None for KITTI-like,
# scene seed, train seed, initial fx range as fractions of W, generator yaw_rate or None).
#   .venv/bin/python results/motion_code_collapse/dev_cameras.py --cameras narrow_dev \
#       --runs-dir runs/dev --out /tmp/dev --set train.steps=500 [--set ...]
# Two names with the same fx, scene seed and yaw_rate hold the same images.
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CAMERAS = {
    "narrow_dev": (1.2, 33, 303, (0.72, 0.80), None),
    "narrow_dev2": (1.2, 35, 305, (0.72, 0.80), None),
    "narrow_dev_halfyaw": (1.2, 33, 303, (0.72, 0.80), 0.025),
    "kitti_dev": (None, 31, 301, (0.76, 0.80), None),
    "scene31_seed303": (None, 31, 303, (0.76, 0.80), None),
    "scene33_kitti": (None, 33, 303, (0.76, 0.80), None),
    "scene33_seed301": (None, 33, 301, (0.76, 0.80), None),
    "scene33_fx07": (0.7, 33, 303, (0.72, 0.80), None),
    "scene33_fx09": (0.9, 33, 303, (0.72, 0.80), None),
    "wide_dev": (0.5, 37, 307, (0.72, 0.80), None),      # ../narrow_steps, question 8
    "wide_dev2": (0.5, 39, 309, (0.72, 0.80), None),
}

spec = importlib.util.spec_from_file_location("intrinsics_recovery",
                                              ROOT / "experiments" / "intrinsics_recovery.py")
recovery = importlib.util.module_from_spec(spec)
spec.loader.exec_module(recovery)
recovery.CAMERAS.clear()
recovery.CAMERAS.update({name: c[:4] for name, c in CAMERAS.items()})


_recovery_dataset = recovery.camera_dataset


def camera_dataset(name: str, data_root: Path) -> Path:
    yaw_rate = CAMERAS[name][4]
    return _recovery_dataset(name, data_root, **({} if yaw_rate is None else {"yaw_rate": yaw_rate}))


recovery.camera_dataset = camera_dataset

if __name__ == "__main__":
    sys.exit(recovery.main(sys.argv[1:]))
