"""Clocks and counters every benchmark shares: repeated timings, peak memory, batches per second."""
from __future__ import annotations

import resource
import time


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: KiB


def timed(fn, repeats: int, warmup: int = 1) -> list[float]:
    """Seconds of each of ``repeats`` calls of ``fn()`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def interleaved_times_ms(runners: dict, repeats: int, warmup: int = 2) -> dict:
    """``{name: [ms per call]}``, the runners called in turn in every repeat: on a shared
    machine a burst of load then slows all of them alike instead of whichever was being
    timed (timed one after the other, two runs gave int8/SavedModel ratios of 6.5x and 1.2x)."""
    for fn in runners.values():
        for _ in range(warmup):
            fn()
    times = {name: [] for name in runners}
    for _ in range(repeats):
        for name, fn in runners.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return times


def dataset_throughput(ds, batches: int, warmup: int, batch: int) -> dict:
    """Samples per second of drawing ``batches`` batches of ``batch`` samples from the
    (repeating) dataset ``ds`` after ``warmup`` untimed ones."""
    it = iter(ds)
    for _ in range(warmup):
        next(it)
    t0 = time.perf_counter()
    for _ in range(batches):
        next(it)
    dt = time.perf_counter() - t0
    return {"samples_per_s": round(batches * batch / dt, 2), "batches": batches,
            "seconds": round(dt, 3)}
