#!/usr/bin/env python3
"""The reliability suite (issue 12): faults and bad input, counted.

    python experiments/reliability.py [--out results] [--quick] [--kills 20] [--fuzz 10000]

Runs, on a tiny synthetic run in a scratch folder:

1. the kill soak (``kills``): SIGKILL at random moments, resume each time;
2. damaged checkpoints, 3. disk full, 4. non-finite values (``runs``);
5. fuzzed parsers (``fuzz``, hypothesis);
6. bad export and inference inputs (``inputs``);

(modules of ``st_monodepth.experiments.reliability``)

and writes ``OUT/reliability.json`` (the counts, every case and what the code said) and
``OUT/reliability.md`` (the table). ``--quick`` is the short form: a few kills and fuzz cases.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
import tempfile
import time
from pathlib import Path

from st_monodepth.experiments import code_version
from st_monodepth.experiments.reliability import runs as R


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", help="folder for reliability.json / .md")
    p.add_argument("--kills", type=int, default=20, help="SIGKILLs of the soak (>= 20)")
    p.add_argument("--steps", type=int, default=60, help="training steps of the killed run")
    p.add_argument("--fuzz", type=int, default=10_000, help="fuzz cases over all parsers")
    p.add_argument("--quick", action="store_true", help="the short form (minutes, not tens)")
    p.add_argument("--work", help="scratch folder (default: a new temporary one)")
    return p.parse_args(argv)


def run_suite(work: Path, kills: int, steps: int, fuzz_cases: int, quick: bool,
              log=print) -> dict:
    from st_monodepth.experiments.reliability import fuzz as F, inputs as I, kills as K
    t0 = time.perf_counter()
    data = R.make_tiny_data(work / "data")
    sections, walls = {}, {}
    for name, fn in (
            ("kill_soak", lambda: K.check_kills(work, data, kills=kills, steps=steps)),
            ("damaged_checkpoints", lambda: R.check_damaged_checkpoints(work, data, quick)),
            ("disk_full", lambda: R.check_disk_full(work, data, quick)),
            ("nonfinite", lambda: R.check_nonfinite(work, data, quick)),
            ("fuzz", lambda: F.check_fuzz(-(-fuzz_cases // F.TARGETS))),
            ("bad_inputs", lambda: I.check_bad_inputs(work))):
        t = time.perf_counter()
        sections[name] = fn()
        walls[name] = round(time.perf_counter() - t, 1)
        if log:
            s = sections[name]
            log(f"{name}: {s.get('passed', s.get('cases'))} / {s.get('tried', s.get('cases'))} "
                f"in {walls[name]:.0f} s")
    kill, ckpt, fuzz, bad = (sections[k] for k in ("kill_soak", "damaged_checkpoints", "fuzz",
                                                   "bad_inputs"))
    return {
        "kills_tried": kill["tried"], "kills_survived": kill["passed"],
        "checkpoints_damaged": ckpt["tried"], "checkpoints_recovered_or_refused": ckpt["passed"],
        "disk_full_tried": sections["disk_full"]["tried"],
        "disk_full_passed": sections["disk_full"]["passed"],
        "nonfinite_tried": sections["nonfinite"]["tried"],
        "nonfinite_passed": sections["nonfinite"]["passed"],
        "fuzz_cases": fuzz["cases"], "fuzz_crashes": fuzz["crashes"],
        "bad_inputs_tried": bad["tried"], "bad_inputs_clear_errors": bad["passed"],
        "steps_lost": kill["steps_lost"], "steps_repeated": kill["steps_repeated"],
        "weights_vs_uninterrupted_max_abs_diff": kill["weights_vs_uninterrupted"]["max_abs_diff"],
        "wall_s": round(time.perf_counter() - t0, 1), "wall_s_by_check": walls,
        "commit": code_version(), "machine": machine(),
        "date": _dt.date.today().isoformat(), "quick": quick, "details": sections,
    }


def machine() -> str:
    import os
    from st_monodepth.runtime import cpu_flags, cpu_model
    simd = "/".join(f.upper() for f in ("avx512f", "avx2") if f in cpu_flags()) or "no AVX2"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu_model()} ({simd}), {os.cpu_count()} cores, {platform.system()}; "
            f"load average {load:.1f} at the end")


def markdown(r: dict) -> str:
    kill = r["details"]["kill_soak"]
    w = kill["weights_vs_uninterrupted"]
    rows = [
        ("1. kill soak (SIGKILL, then resume)", f"{r['kills_survived']} / {r['kills_tried']}",
         "kills by phase " + ", ".join(f"{k} {v}" for k, v in kill["kills_by_phase"].items())
         + f"; steps lost {r['steps_lost']}, repeated {r['steps_repeated']}; final weights vs "
           f"an uninterrupted run (op determinism on): largest absolute difference "
           f"{w['max_abs_diff']:.3g} over {w['tensors_compared']} weight and optimiser tensors"),
        ("2. damaged checkpoints", f"{r['checkpoints_recovered_or_refused']} / {r['checkpoints_damaged']}",
         "fell back to the previous good checkpoint and said so, or refused naming the files"),
        ("3. disk full", f"{r['disk_full_passed']} / {r['disk_full_tried']}",
         "error says the disk is full; previous checkpoint loads; run resumes"),
        ("4. non-finite values", f"{r['nonfinite_passed']} / {r['nonfinite_tried']}",
         "guard trips; no non-finite value in a checkpoint or export; bad on_nonfinite refused"),
        ("5. fuzzed parsers", f"{r['fuzz_crashes']} crashes in {r['fuzz_cases']} cases",
         ", ".join(f"{t['target']} {t['cases']}" for t in r["details"]["fuzz"]["targets"])),
        ("6. bad export / inference inputs", f"{r['bad_inputs_clear_errors']} / {r['bad_inputs_tried']}",
         "clear error or documented resize; no half-written output"),
    ]
    lines = [f"# Reliability under faults and bad input ({'quick form' if r['quick'] else 'full soak'})",
             "", f"`make reliability` (`python experiments/reliability.py`), commit {r['commit']}, "
             f"{r['date']}, {r['machine']}; wall time {r['wall_s'] / 60:.1f} min "
             f"({', '.join(f'{k} {v:.0f} s' for k, v in r['wall_s_by_check'].items())}).", "",
             "| check | survived / tried | what was checked |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += ["", "Every case, and what the code said:", ""]
    for name in ("kill_soak", "damaged_checkpoints", "disk_full", "nonfinite", "bad_inputs"):
        lines.append(f"## {name}")
        lines += [f"- {'ok' if c['ok'] else '**FAILED**'} — {c['case']}: "
                  f"{c['said'].replace(chr(10), ' ')}" for c in r["details"][name]["cases"]]
        lines.append("")
    lines.append("## fuzz")
    for t in r["details"]["fuzz"]["targets"]:
        lines.append(f"- {t['target']}: {t['cases']} cases, {t['refused']} refused with a "
                     f"documented error, {t['crashes']} crashes {t['examples'] or ''}")
    return "\n".join(lines) + "\n"


def main(argv=None):
    args = parse_args(argv)
    kills = 3 if args.quick else args.kills
    fuzz = 270 if args.quick else args.fuzz
    steps = 16 if args.quick else args.steps
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="st_reliability_"))
    work.mkdir(parents=True, exist_ok=True)
    r = run_suite(work, kills, steps, fuzz, args.quick)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reliability.json").write_text(json.dumps(r, indent=2) + "\n")
    (out / "reliability.md").write_text(markdown(r))
    print(f"wrote {out / 'reliability.json'} and {out / 'reliability.md'} "
          f"({r['wall_s'] / 60:.1f} min)")
    failed = (r["kills_survived"] < r["kills_tried"] or r["fuzz_crashes"] or r["steps_lost"]
              or r["steps_repeated"] or r["checkpoints_recovered_or_refused"] < r["checkpoints_damaged"]
              or r["bad_inputs_clear_errors"] < r["bad_inputs_tried"]
              or r["disk_full_passed"] < r["disk_full_tried"]
              or r["nonfinite_passed"] < r["nonfinite_tried"])
    return 1 if failed else 0


if __name__ == "__main__":
    from st_monodepth.cli import run_main
    run_main(main)
