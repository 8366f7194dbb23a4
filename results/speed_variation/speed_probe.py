"""How far each trained demo's predicted translations scale with the true ones, on
odometry drives it was not trained on:

    python results/speed_variation/speed_probe.py DATA_ROOT[,DATA_ROOT...] RUN_DIR... > probe.json

Each ``DATA_ROOT`` is a synthetic dataset (``odometry/`` inside), each ``RUN_DIR`` an
``experiments/demo.py --out`` folder (its ``model/`` SavedModel). Per run, dataset and drive:
t_ate (SE(3)-aligned, no scale, as the demo), the translation scale (the least-squares
factor of predicted on true step lengths) and the mean yaw error on right turns, left turns
and straight steps (``results/trajectory_errors/decompose.py``; files written before
2026-12-25 14:40 UTC have the first two only). A network that measures the motion keeps the scale
near 1 at every speed; one that learned the training drives' mean speed gives
``mean speed / true speed``.

The probe drives of results/speed_variation/README.md:

    python tools/make_synthetic_kitti.py --out DIR/straight_vV --drives 3 --test-drives 2 \\
        --val-drives 0 --frames 100 --height 128 --width 512 --seed 50 --speed V \\
        --yaw-rate 0 --velodyne none
"""
import json
import sys
import tempfile
from pathlib import Path

from st_monodepth.export import load_predictor
from st_monodepth.evaluation import protocols

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "trajectory_errors"))
from decompose import drive_errors  # noqa: E402


def probe(run: Path, roots: list[Path]) -> dict:
    predictor, _ = load_predictor(model=run / "model")
    out = {}
    for root in roots:
        odom = root / "odometry"
        seqs = sorted(p.name for p in (odom / "sequences").iterdir())
        with tempfile.TemporaryDirectory() as tmp:     # evaluate_odometry keeps the poses then
            res = protocols.evaluate_odometry(predictor, odom, seqs, out_dir=tmp)
        out[root.name] = {}
        for s in seqs:
            e = drive_errors(res[s]["_gt"], res[s]["_pred"])
            out[root.name][s] = {"t_ate": round(float(res[s]["t_ate"]), 3),
                                 **{k: e[k] for k in ("translation_scale", "yaw_error_mrad",
                                                      "steps")}}
    return out


def main(roots: str, runs: list[str]) -> None:
    paths = [Path(r) for r in roots.split(",")]
    print(json.dumps({Path(r).name: probe(Path(r), paths) for r in runs}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
