# Predicted rotation (inference mode, the training run's latest checkpoint or CHECKPOINT) on 48 (t, t-1) pairs
# of the first test drive against the ground truth: yaw spread, correlation, slope; t_z; the
# per-axis RMSE; t_z against the truth.
#   .venv/bin/python results/motion_code_collapse/yaw_vs_truth.py RUN_DIR CAMERA [CHECKPOINT]
import sys, numpy as np, cv2
from first_test_pairs import motion_on_test_pairs
out, rel = motion_on_test_pairs(sys.argv[1], sys.argv[2], checkpoint=sys.argv[3] if len(sys.argv) > 3 else None)
gi = np.array([cv2.Rodrigues(r[:3, :3])[0][:, 0] for r in rel])
R = out['rotation']; T = out['translation']
print('pred r_y std %.4f gt r_y std %.4f corr %.2f slope %.2f | t_z mean %.3f std %.3f' % (R[:,1].std(), gi[:,1].std(), np.corrcoef(R[:,1], gi[:,1])[0,1], np.polyfit(gi[:,1], R[:,1], 1)[0], T[:,2].mean(), T[:,2].std()))
tz = rel[:, 2, 3]
print('t_z: pred std %.3f, gt std %.3f, corr %.2f, slope %.2f' % (T[:,2].std(), tz.std(), np.corrcoef(T[:,2], tz)[0,1] if T[:,2].std() > 0 else float('nan'), np.polyfit(tz, T[:,2], 1)[0]))
print('per-pair RMSE (r_x, r_y, r_z) %s rad; pred std %s, gt std %s' % (np.sqrt(((R - gi) ** 2).mean(0)).round(4), R.std(0).round(4), gi.std(0).round(4)))
