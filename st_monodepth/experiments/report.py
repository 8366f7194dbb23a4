"""Reports and output files of the experiment scripts: Markdown reports, LaTeX cells, JSON
and figures, each written atomically."""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

_STARTED = time.perf_counter()     # the importing script's start, near enough


def machine_summary() -> str:
    """CPU model, core count and the speed-relevant CPU flags: what a figure came from."""
    from ..runtime import REPORTED_CPU_FLAGS, cpu_flags, cpu_model
    flags = cpu_flags()
    have = [f for f in REPORTED_CPU_FLAGS if f in flags]
    return f"{cpu_model()}, {os.cpu_count()} cores, CPU flags: {' '.join(have) or 'none reported'}"


@dataclass
class Report:
    """A Markdown report: title, protocol lines, then sections of text/tables. What is
    printed to stdout is exactly what is written to ``results/<stem>.md``.

    Every report carries its provenance (:meth:`provenance`): commit, machine, date, the
    script's wall time (since this package was imported, i.e. the script's start: training
    included, a reused run's own training time is in its ``describe()``), and ``runs``, the
    number of training runs behind it (set by the script)."""
    title: str
    protocol: list[str] = field(default_factory=list)
    sections: list[tuple[str, str]] = field(default_factory=list)
    runs: int | None = None
    _provenance: dict | None = field(default=None, repr=False)

    def add(self, heading: str, body: str) -> None:
        self.sections.append((heading, body.rstrip() + "\n"))

    def provenance(self) -> dict:
        """Fixed at the first call (the script's JSON and Markdown then agree)."""
        if self._provenance is None:
            from .runs import code_version
            self._provenance = {
                "commit": code_version(), "machine": machine_summary(),
                "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                "wall_time_s": round(time.perf_counter() - _STARTED, 1),
                "runs": self.runs}
        return self._provenance

    def markdown(self) -> str:
        p = self.provenance()
        runs = "" if p["runs"] is None else f"; training runs: {p['runs']}"
        lines = [f"# {self.title}", "",
                 f"Commit {p['commit']}; {p['machine']}; {p['date']}; wall time "
                 f"{p['wall_time_s'] / 60:.1f} min for this invocation{runs}.", "", "Protocol:", ""]
        lines += [f"- {p}" for p in self.protocol]
        text = "\n".join(lines) + "\n"
        for heading, body in self.sections:
            text += f"\n## {heading}\n\n{body}" if heading else f"\n{body}"
        return text


def latex_escape(text: str) -> str:
    repl = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
            "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
            "^": r"\textasciicircum{}", "±": r"$\pm$", "δ": r"$\delta$"}
    return "".join(repl.get(ch, ch) for ch in str(text))


def escaped_rows(rows: Sequence[dict], columns: Sequence[str]) -> list[dict]:
    """Rows with string cells LaTeX-escaped (numbers untouched), for format_latex_table(escape=False)."""
    return [{c: (latex_escape(r[c]) if isinstance(r.get(c), str) else r.get(c)) for c in columns}
            for r in rows]


def write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_json(path: Path, obj: Any) -> Path:
    return write_text(path, json.dumps(_jsonable(obj), indent=2) + "\n")


def _jsonable(obj):
    import numpy as np
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def finish(report: Report, results: Path, stem: str, files: Iterable[Path] = ()) -> list[Path]:
    """Write ``<results>/<stem>.md``, print the report and the list of written files."""
    md = write_text(results / f"{stem}.md", report.markdown())
    print(report.markdown())
    written = [md, *files]
    print("wrote: " + ", ".join(str(p) for p in written))
    return written


def fmt_pm(mean: float | None, std: float | None, spec: str = ".4f") -> str:
    if mean is None:
        return "-"
    if std is None:
        return format(mean, spec)
    return f"{format(mean, spec)} ± {format(std, spec)}"


def setup_matplotlib():
    """matplotlib with the non-interactive Agg backend (no display here or in CI)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: Path, dpi: int | None = None, tight: bool = True) -> Path:
    """Lay out (``tight``; not for a figure with a layout engine of its own), write
    (creating the folder) and close ``fig``; returns ``path``."""
    import matplotlib.pyplot as plt
    if tight:
        fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path)
