# The drift test of docs/observability.md ("Where the self-diagnosis is too kind"): per run, the
# change of fx and x0 over the last WINDOW steps from a linear fit to the logged batch means,
# relative to their mean there. Not adopted: it does not separate runs that learned fx.
#   .venv/bin/python results/narrow_steps/drift_check.py 800 RUN/metrics.jsonl ...
import sys

import numpy as np

from st_monodepth.rundir import read_jsonl

NAMES = ("fx", "x0")


def drift(metrics_path: str, window: int) -> tuple[int, dict[str, float]]:
    """The last logged step and, per name, the fitted change over the window / its mean."""
    records = [r for r in read_jsonl(metrics_path) if "fx" in r and "step" in r]
    last = records[-1]["step"]
    recent = [r for r in records if r["step"] > last - window]
    steps = np.array([r["step"] for r in recent], float)
    out = {}
    for name in NAMES:
        values = np.array([r[name] for r in recent], float)
        out[name] = np.polyfit(steps, values, 1)[0] * window / abs(values.mean())
    return last, out


def main(argv: list[str]) -> None:
    window = int(argv[0])
    for path in argv[1:]:
        last, rel = drift(path, window)
        print(f"{path:60s} {last:5d} " + " ".join(f"{k} {100 * v:+.1f}%" for k, v in rel.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
