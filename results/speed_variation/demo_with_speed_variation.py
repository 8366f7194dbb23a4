"""`experiments/demo.py` on the demo's dataset generated with ``speed_variation=A``; every
other argument goes to the demo:

    python results/speed_variation/demo_with_speed_variation.py A --out DIR --data-root ROOT ...

Give a ``--data-root`` of its own: the demo keeps one dataset per root.
"""
import runpy
import sys

from st_monodepth import experiments as C

amplitude = float(sys.argv.pop(1))
demos_dataset = C.default_synthetic


def varied(scale: str = "cpu"):
    cfg = demos_dataset(scale)
    cfg.speed_variation = amplitude
    return cfg


C.default_synthetic = varied
sys.argv[0] = "experiments/demo.py"
runpy.run_path("experiments/demo.py", run_name="__main__")
