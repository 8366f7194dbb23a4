"""A/B runs of training steps in one process: build every variant first, then time their
calls alternately (:func:`.timing.interleaved_times_ms`), so that a burst of load on a shared
machine slows all of them alike. What the results/*/ab_*.py scripts share."""
from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
from typing import Callable


def run_ab(builders: dict[str, Callable[[], tuple[Callable[[], object], float]]], repeats: int,
           json_path: str | None = None, ceiling: dict | None = None,
           extra: dict | None = None) -> dict:
    """Build each of ``builders`` (name -> ``() -> (call, first_loss)``) in order, time the
    calls alternately ``repeats`` times and return (and write to ``json_path``, if given) a
    report: ``machine``, ``ceiling`` (measured here unless given), ``repeats``, ``extra``'s
    keys, ``first_loss``, ``step_ms`` (medians), ``step_ms_min`` and ``seconds``."""
    from .steps import measure_ceiling
    from .suite import machine_info
    from .timing import interleaved_times_ms
    started = time.time()
    report = {"machine": machine_info(),
              "ceiling": measure_ceiling() if ceiling is None else ceiling,
              "repeats": repeats, **(extra or {}),
              "first_loss": {}, "step_ms": {}, "step_ms_min": {}}
    calls = {}
    for name, build in builders.items():
        calls[name], report["first_loss"][name] = build()
        print(name, "first loss", report["first_loss"][name], flush=True)
    width = max(map(len, builders), default=0)
    for name, t in interleaved_times_ms(calls, repeats).items():
        report["step_ms"][name] = statistics.median(t)
        report["step_ms_min"][name] = min(t)
        print(f"{name:{width}s}  median {statistics.median(t):6.1f} ms  min {min(t):6.1f} ms")
    report["seconds"] = round(time.time() - started, 1)
    if json_path:
        with open(json_path, "w") as f:
            json.dump(report, f, indent=1)
    return report


def train_step_call(cfg, prepare: Callable | None = None):
    """``(call, first_loss)`` for :func:`run_ab`: ``cfg``'s training step (freshly seeded
    model, the bench's random batch), built and traced under ``cfg.train.precision`` after
    ``prepare(model)``; ``call()`` runs one more step and returns its loss."""
    from .steps import _model_precision, _train_setup
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
        if prepare is not None:
            prepare(model)
        loss = float(step(batch, 1.0)[0]["loss"])        # traces under this precision
    return (lambda: float(step(batch, 1.0)[0]["loss"])), loss


def precision_ab_main(argv, doc: str, variants: dict, build: Callable) -> int:
    """The command line of an A/B script over precisions x ``variants``: ``--json PATH``,
    ``--repeats N`` (40) and ``--precisions`` (float32,mixed_bfloat16); ``build(precision,
    variant)`` returns ``(call, first_loss)`` for one of ``variants``' values."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--precisions", default="float32,mixed_bfloat16")
    args = p.parse_args(argv)
    builders = {f"{precision} / {name}": functools.partial(build, precision, variant)
                for precision in args.precisions.split(",") for name, variant in variants.items()}
    run_ab(builders, args.repeats, args.json, extra={"variants": variants})
    return 0
