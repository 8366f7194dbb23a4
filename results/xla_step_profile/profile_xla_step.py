"""Where the cpu preset's XLA-compiled training step spends its time, by XLA thunk, grouped by
what runs it: oneDNN calls, YNNPACK fusions (by the fused computation's root op), XLA's own
convolutions and fusions.

    python results/xla_step_profile/profile_xla_step.py OUT.json [SECTION.KEY=VALUE ...]

XLA records its thunks in the TF profiler only with ``--xla_cpu_enable_xprof_traceme``, and
names their kinds only in its HLO dump, so this sets both in ``XLA_FLAGS`` before the first
compilation (in a temporary folder). Times are summed over XLA's two worker threads, per step;
the trace events' own cost inflates short thunks, so the totals exceed what the step takes.
"""
import collections, glob, json, os, re, sys, tempfile

dump = tempfile.mkdtemp(prefix="xla_dump_")
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_xprof_traceme=true"
                           f" --xla_dump_to={dump} --xla_dump_hlo_as_text").strip()

from st_monodepth.bench.profile import profiled_op_times, xla_thunk_times
from st_monodepth.bench.steps import _model_precision, _train_setup
from st_monodepth.config import Config

CALLS = 5


def fusion_roots(paths):
    """``{fusion instruction name: root op of the computation it calls}`` from optimised HLO."""
    kinds = {}
    for path in paths:
        text = open(path).read()
        roots, current = {}, None
        for line in text.splitlines():
            head = re.match(r"^%(\S+) \(", line)
            if head:
                current = head.group(1)
            if current and line.strip().startswith("ROOT"):
                op = re.search(r"= \S+ (\S+?)\(", line)
                roots[current], current = (op.group(1) if op else "?"), None
        for m in re.finditer(r"%(\S+) = \S+ fusion\(.*?calls=%(\S+?),", text):
            kinds[m.group(1)] = roots.get(m.group(2), "?")
    return kinds


def group(name, kinds):
    if "__onednn$" in name:
        return "oneDNN " + name.rsplit("$", 1)[1]
    if name.startswith("ynn_fusion"):
        return "YNNPACK " + kinds.get(name, "?")
    if name.startswith("convolution"):
        return "XLA convolution " + name.split(".")[0]
    if "fusion" in name:
        return "XLA fusion, root " + kinds.get(name, "?")
    return "other " + re.sub(r"[.0-9]+$", "", name)


out_path, overrides = sys.argv[1], sys.argv[2:]
cfg = Config.load("cpu").override(["train.precision=float32", *overrides])
with _model_precision(cfg):
    _, step, batch = _train_setup(cfg)
    for _ in range(3):
        float(step(batch, 1.0)[0]["loss"])
    thunks = profiled_op_times(lambda: float(step(batch, 1.0)[0]["loss"]), CALLS,
                               reader=xla_thunk_times)
kinds = fusion_roots(glob.glob(os.path.join(dump, "*after_optimizations.txt")))
groups = collections.Counter()
for name, t in thunks.items():
    groups[group(name, kinds)] += t
total = sum(groups.values())
report = {"overrides": overrides, "xla_flags": os.environ["XLA_FLAGS"].replace(dump, "DUMP"),
          "xla_onednn": step.xla_onednn, "calls": CALLS, "thunk_ms_per_step": 1e3 * total,
          "groups_ms": {k: round(1e3 * v, 2) for k, v in groups.most_common()},
          "top_thunks_ms": {k: round(1e3 * v, 2) for k, v in thunks.most_common(25)}}
json.dump(report, open(out_path, "w"), indent=1)
for k, v in groups.most_common(14):
    print(f"{1e3 * v:8.2f} ms {100 * v / total:5.1f} %  {k}")
