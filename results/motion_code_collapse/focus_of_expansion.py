# x0, fx and the predicted translation over 48 (t, t-1) pairs of the first test drive: the
# focus of expansion x0 + fx t_x / t_z that forward motion pins, against the truth.
#   .venv/bin/python results/motion_code_collapse/focus_of_expansion.py RUN_DIR CAMERA
# (CAMERA: reads data/camera_CAMERA; for the demo's data link data/camera_demo -> data/synthetic_cpu)
import sys, numpy as np
from first_test_pairs import motion_on_test_pairs
out, rel = motion_on_test_pairs(sys.argv[1], sys.argv[2])
T = out['translation'].reshape(-1, 3); K = out['intrinsics'].reshape(-1, 4)
gt_t = rel[:, :3, 3]
foe = K[:, 2] + K[:, 0] * T[:, 0] / T[:, 2]
print(sys.argv[1], 'x0 %.1f fx %.1f | t_x/t_z pred %.4f gt %.4f | FOE pred %.1f' % (
    K[:, 2].mean(), K[:, 0].mean(), (T[:, 0] / T[:, 2]).mean(), (gt_t[:, 0] / gt_t[:, 2]).mean(), foe.mean()))
