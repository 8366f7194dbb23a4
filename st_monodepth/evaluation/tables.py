"""Result tables: GitHub markdown, LaTeX and CSV."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np


def _format_cell(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (float, np.floating)):
        if math.isnan(value):
            return "-"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return format(float(value), fmt)
    return str(value)


def _cells(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
           floatfmt: str | Mapping[str, str]) -> list[list[str]]:
    def fmt_of(col: str) -> str:
        if isinstance(floatfmt, str):
            return floatfmt
        return floatfmt.get(col, ".4f")
    return [[_format_cell(row.get(c), fmt_of(c)) for c in columns] for row in rows]


def format_markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                          floatfmt: str | Mapping[str, str] = ".4f",
                          headers: Sequence[str] | None = None) -> str:
    """A GitHub-markdown table. ``floatfmt`` is a format spec for every float column or a
    ``{column: spec}`` dict (default ".4f"); missing values, None and NaN print as "-"."""
    headers = list(columns) if headers is None else list(headers)
    body = _cells(rows, columns, floatfmt)
    lines = ["| " + " | ".join(headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def parse_markdown_tables(text: str) -> list[list[dict[str, str]]]:
    """Every GitHub-markdown table in ``text`` (as :func:`format_markdown_table` writes
    them), each a list of ``{header: cell}`` rows with the cells stripped: what a reader of
    a results file sees, for checking it against the JSON written beside it."""
    tables, block = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|") and line.rstrip().endswith("|"):
            block.append([c.strip() for c in line.strip()[1:-1].split("|")])
            continue
        if len(block) >= 2 and set("".join(block[1])) <= set("-: "):
            header = block[0]
            tables.append([dict(zip(header, row)) for row in block[2:]])
        block = []
    return tables


_LATEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$",
                  "#": r"\#", "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}"}


def _latex_escape(text: str) -> str:
    return "".join(_LATEX_ESCAPES.get(ch, ch) for ch in text)


def format_latex_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                       floatfmt: str | Mapping[str, str] = ".4f",
                       headers: Sequence[str] | None = None,
                       caption: str | None = None, label: str | None = None,
                       escape: bool = True) -> str:
    """A LaTeX ``tabular`` (wrapped in ``table`` when a caption or label is given).

    With ``escape`` (default) cells, headers and caption are escaped (``_``, ``%``,
    ``&``...), so pass plain text; use ``escape=False`` to pass LaTeX such as
    ``$\\delta<1.25$`` headers. First column left-aligned, the rest centred.
    """
    headers = list(columns) if headers is None else list(headers)
    body = _cells(rows, columns, floatfmt)
    esc = _latex_escape if escape else (lambda text: text)
    spec = "l" + "c" * (len(columns) - 1)
    lines = [f"\\begin{{tabular}}{{{spec}}}", "\\hline",
             " & ".join(esc(h) for h in headers) + " \\\\", "\\hline"]
    lines += [" & ".join(esc(c) for c in r) + " \\\\" for r in body]
    lines += ["\\hline", "\\end{tabular}"]
    if caption is None and label is None:
        return "\n".join(lines) + "\n"
    wrapped = ["\\begin{table}[t]", "\\centering"]
    if caption is not None:
        wrapped.append(f"\\caption{{{esc(caption)}}}")
    if label is not None:
        wrapped.append(f"\\label{{{label}}}")
    return "\n".join(wrapped + lines + ["\\end{table}"]) + "\n"


def write_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]],
              columns: Sequence[str]) -> None:
    """Write ``rows`` (dicts) to a CSV with a header of ``columns``.

    Floats are written with full precision (repr) so the CSV is the machine-readable
    record; missing values and None are empty cells. Parent folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(list(columns))
        for row in rows:
            out = []
            for c in columns:
                v = row.get(c)
                if v is None:
                    out.append("")
                elif isinstance(v, (float, np.floating)):
                    out.append(repr(float(v)))
                elif isinstance(v, np.integer):
                    out.append(str(int(v)))
                else:
                    out.append(str(v))
            writer.writerow(out)
