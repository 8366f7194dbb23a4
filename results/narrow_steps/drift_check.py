# The drift test of docs/observability.md ("Where the self-diagnosis is too kind"): per run, the
# change of fx and x0 over the last WINDOW steps from a linear fit to the logged batch means,
# relative to their mean there. Not adopted: it does not separate runs that learned fx.
#   .venv/bin/python results/narrow_steps/drift_check.py 800 RUN/metrics.jsonl ...
import json, sys, glob, numpy as np
def drift(path, window, names=("fx","x0")):
    rs=[json.loads(l) for l in open(path)]
    rs=[r for r in rs if "fx" in r and "step" in r]
    last=rs[-1]["step"]; w=[r for r in rs if r["step"]>last-window]
    s=np.array([r["step"] for r in w],float)
    out={}
    for n in names:
        v=np.array([r[n] for r in w],float)
        slope=np.polyfit(s,v,1)[0]
        out[n]=slope*window/abs(v.mean())
    return last,out
for p in sys.argv[2:]:
    last,o=drift(p,int(sys.argv[1]))
    print(f"{p:60s} {last:5d} "+" ".join(f"{k} {100*v:+.1f}%" for k,v in o.items()))
