"""The kill soak: a tiny training run SIGKILLed at random moments and resumed each time.

The parent (:func:`check_kills`) starts this file as a worker again and again on one run
folder. Each worker resumes the run, trains it to ``--steps`` and exports it; it carries an
armed fault: at the N-th train step, checkpoint write, metrics append or export it SIGKILLs
itself after a random delay (a metrics append is cut half-way through its line, the way a
kill inside ``write`` would leave it). After each kill the parent checks that every
checkpoint on disk loads and that ``metrics.jsonl`` holds each step once; the next worker
reports where it resumed, which must be the newest checkpoint that was complete. At the end
the run's final weights are compared with an uninterrupted run's, both under
``tf.config.experimental.enable_op_determinism``.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ...rundir import RunDir
from . import runs as R

PHASES = ("step", "checkpoint", "metrics", "export")


def _die_after(delay_s: float) -> None:
    t = threading.Timer(delay_s, lambda: os.kill(os.getpid(), signal.SIGKILL))
    t.daemon = True
    t.start()


def _arm(phase: str, nth: int, delay_s: float, events: Path) -> None:
    """Patch the worker so that it kills itself at the ``nth`` call of ``phase``."""
    import tensorflow as tf
    from st_monodepth import export, rundir, training
    calls = {"n": 0}

    def log(what):
        with open(events, "a") as f:
            f.write(json.dumps({"phase": what}) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def hit() -> bool:
        calls["n"] += 1
        return calls["n"] == nth

    if phase == "step":
        original_step = training.TrainStep.__call__

        def step(self, *args, **kwargs):
            if hit():
                log("step")
                _die_after(delay_s)
            return original_step(self, *args, **kwargs)
        training.TrainStep.__call__ = step
    elif phase == "checkpoint":
        original_save = tf.train.CheckpointManager.save

        def save(self, *args, **kwargs):
            if hit():
                log("checkpoint")
                _die_after(delay_s)
            return original_save(self, *args, **kwargs)
        tf.train.CheckpointManager.save = save
    elif phase == "metrics":
        def append(f, record, path):
            if hit():
                log("metrics")
                line = json.dumps(record) + "\n"
                f.write(line[: random.Random(nth).randrange(1, len(line) - 1)])
                f.flush()
                os.kill(os.getpid(), signal.SIGKILL)
            rundir.append_jsonl(f, record, path)
        # Patched where the trainer looks it up (its module imported the function by name).
        training.trainer.append_jsonl = append
    elif phase == "export":
        original_export = export.export_saved_model

        def export_saved_model(*args, **kwargs):
            log("export")
            _die_after(delay_s)
            return original_export(*args, **kwargs)
        export.export_saved_model = export_saved_model


def worker(argv: list[str]) -> int:
    """``worker RUN DATA STEPS MODEL [PHASE NTH DELAY_S]``: resume, train, export."""
    run, data, steps, model = Path(argv[0]), Path(argv[1]), int(argv[2]), Path(argv[3])
    import tensorflow as tf
    tf.config.experimental.enable_op_determinism()
    from st_monodepth import export, training
    if len(argv) > 4:
        _arm(argv[4], int(argv[5]), float(argv[6]), run.parent / f"{run.name}.events.jsonl")
    original_restore = training.Trainer.restore

    def restore(self):
        step = original_restore(self)
        with open(run.parent / f"{run.name}.resumes.jsonl", "a") as f:
            f.write(json.dumps({"resumed_from": step}) + "\n")
        return step
    training.Trainer.restore = restore
    cfg = R.tiny_config()
    R.trainer_for(cfg, data, run).fit(resume=True, steps=steps, progress=False)
    export.export_run(run, model, baseline_m=0.5)
    return 0


def _spawn(run: Path, data: Path, steps: int, model: Path, fault: tuple = ()) -> int:
    cmd = [sys.executable, "-m", __name__, "worker", str(run), str(data), str(steps),
           str(model), *map(str, fault)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900,
                       env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"})
    if r.returncode not in (0, -signal.SIGKILL):
        raise RuntimeError(f"worker failed ({r.returncode}): {r.stderr[-3000:]}")
    return r.returncode


def _last_lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def _metrics_state(run: Path) -> tuple[list[int], bool]:
    """Logged steps (torn tail dropped) and whether the file ends in a torn line."""
    from st_monodepth.rundir import RunDir, read_jsonl
    path = RunDir(run).metrics
    text = path.read_text() if path.exists() else ""
    return [r["step"] for r in read_jsonl(path)], bool(text) and not text.endswith("\n")


def _newest_complete(run: Path) -> int:
    from st_monodepth.checkpoints import checkpoint_prefixes, checkpoint_step
    bad = set(p.split(":")[0] for p in R.checkpoint_problems(RunDir(run).checkpoints))
    good = [p for p in checkpoint_prefixes(RunDir(run).checkpoints) if p not in bad]
    return checkpoint_step(good[-1]) if good else 0


def _final_weights(run: Path) -> dict:
    import tensorflow as tf
    from st_monodepth.checkpoints import checkpoint_prefixes
    reader = tf.train.load_checkpoint(checkpoint_prefixes(RunDir(run).checkpoints)[-1])
    return {k: reader.get_tensor(k) for k in reader.get_variable_to_shape_map()
            if k.startswith("model/") or k.startswith("optimizer")}


def check_kills(work: Path, data: Path, kills: int = 24, steps: int = 60, seed: int = 0) -> dict:
    """SIGKILL a run ``kills`` times (the last few during export), resume after each; returns
    the counts of the issue (kills tried / survived, steps lost / repeated) and the case log."""
    import numpy as np
    rng = random.Random(seed)
    run, model = work / "kill_run", work / "kill_model"
    cases, lost, repeated = [], 0, 0
    export_kills = max(2, kills // 6)
    expected_resume = 0
    for i in range(kills):
        phase = "export" if i >= kills - export_kills else rng.choice(PHASES[:3])
        nth = 1 if phase == "export" else rng.randint(1, 4)
        delay = rng.uniform(0.2, 3.0) if phase == "export" else rng.uniform(0.0, 0.05)
        code = _spawn(run, data, steps, model, (phase, nth, round(delay, 4)))
        events = _last_lines(run.parent / f"{run.name}.events.jsonl")
        resumes = _last_lines(run.parent / f"{run.name}.resumes.jsonl")
        logged, torn = _metrics_state(run)
        problems = R.checkpoint_problems(RunDir(run).checkpoints)
        resumed_from = resumes[-1]["resumed_from"] if resumes else None
        lost += len(set(range(1, max(logged, default=0) + 1)) - set(logged))
        repeated += len(logged) - len(set(logged))
        ok = (code == -signal.SIGKILL and resumed_from == expected_resume and not problems
              and logged == list(range(1, len(logged) + 1)))
        cases.append({"case": f"kill {i + 1}: {phase} #{nth} +{delay:.3f}s", "ok": ok,
                      "said": f"exit {code}; resumed from {resumed_from} (expected "
                              f"{expected_resume}); logged steps 1..{len(logged)}"
                              f"{' + torn line' if torn else ''}; damaged checkpoints: "
                              f"{problems or 'none'}; killed in: {events[-1]['phase'] if events else '-'}"})
        expected_resume = _newest_complete(run)
    code = _spawn(run, data, steps, model)                       # to the end, no fault
    logged, torn = _metrics_state(run)
    from st_monodepth.predictors import open_model
    exported = open_model(model).depth(np.zeros((32, 128, 3), np.uint8))["depth"].shape
    leftovers = [p.name for p in work.glob(".kill_model.*")]
    final_ok = (code == 0 and logged == list(range(1, steps + 1)) and not torn
                and _newest_complete(run) == steps and not leftovers)
    cases.append({"case": "final resume to the end, then export", "ok": final_ok,
                  "said": f"exit {code}; logged steps {logged[:1]}..{logged[-1:]} ({len(logged)}"
                          f" records for {steps} steps); export loads, depth {exported}; "
                          f"staging leftovers {leftovers or 'none'}"})
    lost += steps - len(set(logged))
    repeated += len(logged) - len(set(logged))
    reference = work / "kill_reference"
    _spawn(reference, data, steps, work / "kill_reference_model")
    a, b = _final_weights(run), _final_weights(reference)
    diffs = {k: float(np.max(np.abs(a[k].astype(np.float64) - b[k]))) if a[k].size else 0.0
             for k in a if k in b}
    max_diff = max(diffs.values()) if diffs else float("nan")
    return {"tried": kills, "passed": sum(c["ok"] for c in cases[:-1]), "final_ok": final_ok,
            "steps": steps, "steps_lost": lost, "steps_repeated": repeated,
            "kills_by_phase": {p: sum(c["case"].split()[2] == p for c in cases[:-1])
                               for p in PHASES},
            "weights_vs_uninterrupted": {
                "max_abs_diff": max_diff, "tensors_compared": len(diffs),
                "tensors_differing": sorted(k for k, d in diffs.items() if d > 0)[:10],
                "keys_missing": sorted(set(b) ^ set(a))[:10]},
            "cases": cases}


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "worker":
        sys.exit(worker(sys.argv[2:]))
    sys.exit(f"usage: python -m {__spec__.name} worker RUN DATA STEPS MODEL [PHASE NTH DELAY_S]")
