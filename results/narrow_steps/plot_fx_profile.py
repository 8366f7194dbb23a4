# The profiles of fx_profile.py in one figure: the loss above each profile's lowest grid
# point, against fx / truth, with the run's learned fx marked.
#   .venv/bin/python results/narrow_steps/plot_fx_profile.py OUT.png LABEL=PROFILE.json ...
import json, sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main(out, entries):
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for entry in entries:
        label, path = entry.rsplit("=", 1)
        p = json.load(open(path))
        x = [r["fx_over_truth"] for r in p["rows"]]
        y = [r["loss"] for r in p["rows"]]
        line, = ax.plot(x, [v - min(y) for v in y], marker="o", ms=3,
                        label=f"{label}: argmin {p['argmin_fx_over_truth']:.3f}")
        if p["profile"] != "B":
            learned = p["learned_K_px"][0] / p["truth_K_px"][0]
            ax.axvline(learned, color=line.get_color(), ls=":", lw=1)
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xlabel("fx / truth (every pair's pose re-optimised at each fx)")
    ax.set_ylabel("temporal loss above the profile's lowest point")
    ax.set_title("Where the temporal loss wants fx (dotted: the run's learned fx)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
