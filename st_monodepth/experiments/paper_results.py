"""The numbers published in Chen et al., IROS 2021, as data.

Everything here is quoted from the paper's LaTeX source (Tables I, II, III and the
"Run-Time Evaluation" section). These are **published results on KITTI**, not results of
this implementation; the experiment scripts print them next to our own measurements and
label them as such. ``None`` stands for the paper's "-" (not reported / not applicable).

tests/test_experiments.py re-parses the LaTeX tables (when the paper text is available) and
checks every number here against them, so a typo cannot slip in.
"""
from __future__ import annotations

from dataclasses import dataclass

PAPER = "Chen et al., IROS 2021"

TABLE1_SOURCE = "published, KITTI Eigen split"
TABLE2_SOURCE = "published, KITTI odometry"
TABLE3_SOURCE = "published, KITTI 2011_09_28"
RUNTIME_SOURCE = "published, KITTI"

DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


@dataclass(frozen=True)
class DepthRow:
    """One row of Table I. ``ac``/``comb``/``intr`` are "Y", "N" or "-" as printed."""
    method: str
    cite: str                  # the paper's citation key
    type: str                  # D, T, S or ST
    ac: str                    # additional components (pre-/post-processing)
    comb: str                  # pose and depth networks combined
    intr: str                  # regresses camera intrinsics
    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float | None
    a1: float | None
    a2: float | None
    a3: float | None

    def metrics(self) -> dict[str, float | None]:
        return {k: getattr(self, k) for k in DEPTH_METRICS}


# Table I. Eigen split, depth capped at 80 m, Garg crop ("Cropped regions from [Godard2017]").
TABLE1_TRAIN_SET_MEAN = DepthRow("Train Set Mean", "", "D", "-", "-", "-",
                                 0.361, 4.826, 8.102, 0.377, 0.638, 0.804, 0.894)

TABLE1_ROWS: tuple[DepthRow, ...] = (
    DepthRow("Zou et al.", "Zou2018", "T", "Y", "N", "N", 0.150, 1.124, 5.507, 0.223, 0.806, 0.933, 0.973),
    DepthRow("Yin et al.", "Yin2018", "T", "Y", "N", "N", 0.149, 1.060, 5.567, 0.226, 0.796, 0.935, 0.975),
    DepthRow("Chen et al.", "Chen2019", "T", "N", "N", "Y", 0.135, 1.070, 5.230, 0.210, 0.841, 0.948, 0.980),
    DepthRow("Gordon et al.", "Gordon2019", "T", "Y", "N", "Y", 0.128, 0.959, 5.230, None, None, None, None),
    DepthRow("Guizilini et al.", "guizilini20203d", "T", "Y", "N", "N", 0.111, 0.785, 4.601, 0.189, 0.878, 0.960, 0.982),
    DepthRow("Garg et al.", "Garg2016", "S", "N", "-", "N", 0.177, 1.169, 5.285, 0.282, 0.727, 0.896, 0.958),
    DepthRow("Godard et al.", "Godard2017", "S", "N", "-", "N", 0.148, 1.344, 5.927, 0.247, 0.803, 0.922, 0.964),
    DepthRow("Poggi et al.", "Poggi2018", "S", "N", "-", "N", 0.163, 1.399, 6.253, 0.262, 0.759, 0.911, 0.961),
    DepthRow("Pillai et al.", "pillai2019superdepth", "S", "N", "N", "N", 0.116, 0.935, 5.158, 0.210, 0.842, 0.945, 0.977),
    DepthRow("Luo et al.", "luo2019every", "ST", "Y", "N", "N", 0.127, 0.936, 5.008, 0.209, 0.841, 0.946, 0.979),
    DepthRow("Godard et al.", "Godard_digging_2019", "ST", "Y", "N", "N", 0.127, 1.031, 5.266, 0.221, 0.836, 0.943, 0.974),
    DepthRow("Li et al.", "Li2018", "ST", "N", "N", "N", 0.183, 1.730, 6.570, 0.268, None, None, None),
    DepthRow("Babu et al.", "Babu2018", "ST", "N", "N", "N", 0.139, 1.174, 5.590, 0.239, 0.812, 0.930, 0.968),
    DepthRow("Zhan et al.", "Zhan2018", "ST", "N", "N", "N", 0.144, 1.391, 5.869, 0.241, 0.803, 0.928, 0.969),
    DepthRow("Ours (Chen et al. 2021)", "", "ST", "N", "Y", "Y", 0.141, 1.227, 5.629, 0.239, 0.809, 0.927, 0.962),
)

# Table II: absolute trajectory error, translation t_ate and rotation r_ate, on KITTI
# odometry sequences 00, 04, 05, 07 (not in the paper's training set). The paper cites
# Sturm et al. (2012) for ATE-RMSE; it states no unit for r_ate (radians by its magnitude
# is our reading, not the paper's statement).
TABLE2_SEQUENCES = ("00", "04", "05", "07")
TABLE2_METHODS = ("Ours", "UnDEMoN", "SfMLearner", "VISO-M")
TABLE2_CITES = {"Ours": "", "UnDEMoN": "Babu2018", "SfMLearner": "Zhou2017",
                "VISO-M": "geiger2011stereoscan"}
TABLE2: dict[str, dict[str, tuple[float, float]]] = {   # method -> seq -> (t_ate, r_ate)
    "Ours": {"00": (0.0712, 0.0014), "04": (0.0962, 0.0016), "05": (0.0689, 0.0009),
             "07": (0.0753, 0.0013)},
    "UnDEMoN": {"00": (0.0644, 0.0013), "04": (0.0974, 0.0008), "05": (0.0696, 0.0009),
                "07": (0.0742, 0.0011)},
    "SfMLearner": {"00": (0.7366, 0.0040), "04": (1.5521, 0.0027), "05": (0.7260, 0.0036),
                   "07": (0.5255, 0.0036)},
    "VISO-M": {"00": (0.1747, 0.0009), "04": (0.2184, 0.0009), "05": (0.3787, 0.0013),
               "07": (0.4803, 0.0018)},
}

# Table III: intrinsics learned during training, mean +- std over ten independent models,
# each trained on a different 2011_09_28 sequence (image_02), pixels at the training
# resolution (512 x 256; "ground truth values have been adjusted to match the scaling and
# cropping done for training").
TABLE3_RESOLUTION = (512, 256)      # width, height
TABLE3_RUNS = 10
TABLE3: dict[str, tuple[float, float, float]] = {   # parameter -> (learned mean, std, GT)
    "fx": (298.4, 2.3, 295.8),
    "fy": (483.1, 3.6, 489.2),
    "x0": (254.8, 2.4, 252.7),
    "y0": (127.8, 1.7, 124.9),
}
TABLE3_NAMES = {"fx": "Horizontal Focal Length (fx)", "fy": "Vertical Focal Length (fy)",
                "x0": "Horizontal Principal Point (x0)", "y0": "Vertical Principal Point (y0)"}

# Run-time section and Fig. 6.
RUNTIME = {
    "params_separate_m": 30.0,      # "~30 million" with a 7-layer pose/intrinsics CNN
    "params_combined_m": 27.6,      # "~27.6 million" with the common encoder
    "savings_percent": 8.0,         # "around an 8% savings"
    "extra_params_m": 2.4,          # "the additional 2.4 million parameters"
    "curves_cross_epoch": 20,       # losses "cross paths (roughly at 20 epochs)"
    "runs": 10,                     # "across ten independent runs for each model"
    "epochs": 100,                  # "the first 100 epochs"
}
RUNTIME_TEXT = (
    "separate (7-layer pose CNN) ~30 M vs combined (common encoder) ~27.6 M trainable "
    "parameters (~8 % savings, 2.4 M fewer); mean +- std training loss per epoch over 10 runs "
    "for 100 epochs: combined starts lower, the curves cross at roughly 20 epochs, separate "
    "ends lower. The paper reports no seconds per epoch.")
