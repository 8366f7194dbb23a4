"""The committed results (results/): every table a reader sees in a Markdown report parses
and says what the JSON written beside it says, and carries its provenance."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from st_monodepth.evaluation import parse_markdown_tables
from st_monodepth.experiments import fmt_pm
from st_monodepth.experiments import paper_results as P

RESULTS = Path(__file__).resolve().parents[1] / "results"

# The experiment tables (make table1 table2 intrinsics-study loss-curves) committed so far;
# TABLE1_RERUN / TABLE3_RERUN are later `make table1` / `make intrinsics-study` (FC head)
# invocations that trained from scratch, kept as their end-to-end timing records.
TABLE1_RERUN = "table1_rerun/table1"
TABLE3_RERUN = "table3_fc_rerun/table3"
COMMITTED = ("table1", "table2", "table3", TABLE1_RERUN, TABLE3_RERUN, "loss_curves")


def load(stem: str) -> tuple[str, dict, list[list[dict]]]:
    md, js = RESULTS / f"{stem}.md", RESULTS / f"{stem}.json"
    assert md.is_file() and js.is_file(), f"{stem}: both {md.name} and {js.name} must be committed"
    text = md.read_text()
    info = json.loads(js.read_text())
    tables = parse_markdown_tables(text)
    assert tables, f"{md} holds no table"
    return text, info, tables


def committed(stem: str) -> bool:
    return (RESULTS / f"{stem}.md").is_file()


@pytest.mark.parametrize("stem", COMMITTED)
def test_report_carries_its_provenance(stem):
    if not committed(stem):
        pytest.skip(f"results/{stem}.md is not committed yet")
    text, info, _ = load(stem)
    prov = info["provenance"]
    assert prov["commit"] and prov["machine"] and prov["wall_time_s"] > 0
    assert f"Commit {prov['commit']}; {prov['machine']}" in text
    assert f"training runs: {prov['runs']}" in text


def row_with(table: list[dict], **cells) -> dict:
    found = [r for r in table if all(r.get(k) == v for k, v in cells.items())]
    assert len(found) == 1, f"{len(found)} rows with {cells}"
    return found[0]


@pytest.mark.parametrize("stem", ("table1", TABLE1_RERUN))
def test_table1_markdown_agrees_with_its_json(stem):
    if not committed(stem):
        pytest.skip(f"results/{stem}.md is not committed yet")
    _, info, tables = load(stem)
    table = tables[0]
    headers = dict(zip(["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"],
                       ["Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²",
                        "δ<1.25³"]))
    assert len(table) == len(info["rows"])
    for row in info["rows"]:
        md = row_with(table, Method=row["method"], Source=row["source"])
        for key, header in headers.items():
            want = "-" if row[key] is None else f"{row[key]:.3f}"
            assert md[header] == want, (row["method"], key)
    measured = [r for r in info["rows"] if r["source"].startswith("this implementation")]
    assert {"combined", "separate"} <= set(info["models"])
    for arch, model in info["models"].items():
        name = "Ours (this implementation)" if arch == "combined" else \
            "Ours, separate pose CNN (this implementation)"
        row = next(r for r in measured if r["method"] == name)
        assert row["abs_rel"] == pytest.approx(model["metric"]["abs_rel"])


def test_table2_markdown_agrees_with_its_json():
    if not committed("table2"):
        pytest.skip("results/table2.md is not committed yet")
    _, info, tables = load("table2")
    ours, published = tables[0], tables[1]
    assert len(ours) == len(info["rows"]) and len({r["sequence"] for r in info["rows"]}) >= 4
    for row in info["rows"]:
        md = row_with(ours, **{"Seq.": row["sequence"], "Method": row["method"]})
        assert md["t_ate (m)"] == f"{row['t_ate']:.4f}"
        assert md["r_ate (rad)"] == f"{row['r_ate']:.4f}"
        assert md["ATE-5 (m)"] == fmt_pm(row["ate5_mean"], row["ate5_std"])
    for seq in P.TABLE2_SEQUENCES:
        row_with(published, **{"Seq.": seq})


@pytest.mark.parametrize("stem", ("table3", TABLE3_RERUN))
def test_table3_markdown_agrees_with_its_json(stem):
    if not committed(stem):
        pytest.skip(f"results/{stem}.md is not committed yet")
    _, info, tables = load(stem)
    main = tables[0]
    assert len(info["runs"]) >= 5
    for head, aggs in table3_heads(info).items():
        learned_col = TABLE3_LEARNED_COLUMN[head]
        assert learned_col in main[0], (head, list(main[0]))
        for name, agg in aggs.items():
            md = row_with(main, **{"Camera parameter": P.TABLE3_NAMES[name]})
            assert md[learned_col] == fmt_pm(agg["learned"], agg["learned_std"], ".1f"), \
                (head, name)


# Table III's learned-value column of each intrinsics head, as the study prints it.
TABLE3_LEARNED_COLUMN = {"fc": "Learned, ours (256x64)",
                         "per_sequence": "Learned, ours per-sequence (256x64)"}


def table3_heads(info: dict) -> dict[str, dict]:
    """``{head: {parameter: aggregate}}`` (a study of the FC head alone has only "aggregate")."""
    return info.get("aggregate_by_head") or {"fc": info["aggregate"]}


def test_loss_curves_markdown_agrees_with_its_json():
    if not committed("loss_curves"):
        pytest.skip("results/loss_curves.md is not committed yet")
    _, info, tables = load("loss_curves")
    per_epoch = next(t for t in tables if t and "Epoch" in t[0])
    assert all(len(info["runs"][a]) >= 2 for a in ("combined", "separate"))
    for md in per_epoch:
        e = int(md["Epoch"]) - 1
        for arch, header in (("combined", "Combined"), ("separate", "Separate")):
            c = info["curves"][arch]
            assert md[header] == fmt_pm(c["mean"][e], c["std"][e]), (arch, e + 1)
    timing = next(t for t in tables if t and "Variant" in t[0])
    for md in timing:
        assert md["s/step (same)"] == f"{info['timing'][md['Variant']]['step_s']:.3f}"


# ------------------------------------------------------------------------------------------
# The README's Results section shows these rows exactly.
# ------------------------------------------------------------------------------------------
README = RESULTS.parent / "README.md"
DEPTH = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def readme_table1_rows(info: dict) -> list[str]:
    return ["| " + " | ".join([r["method"]] + [f"{r[k]:.3f}" for k in DEPTH]) + " |"
            for r in info["rows"] if r["source"].startswith("this implementation")]


def readme_table2_rows(info: dict) -> list[str]:
    return [f"| {r['sequence']} | {r['method']} | {r['t_ate']:.3f} | {r['r_ate']:.4f} | "
            f"{fmt_pm(r['ate5_mean'], r['ate5_std'])} |" for r in info["rows"]]


def readme_loss_curves_rows(info: dict) -> list[str]:
    c, t = info["curves"], info["timing"]
    return [f"combined **{t['combined']['step_s']:.3f} s**",
            f"separate\n**{t['separate']['step_s']:.3f} s**"] + [
        f"| {e + 1} | {fmt_pm(c['separate']['mean'][e], c['separate']['std'][e])} | "
        f"{fmt_pm(c['combined']['mean'][e], c['combined']['std'][e])} |"
        for e in range(len(c["combined"]["mean"]))]


def readme_table3_rows(info: dict) -> list[str]:
    heads = table3_heads(info)
    rows = []
    for name in ("fx", "fy", "x0", "y0"):
        cells = [name]
        for aggs in heads.values():
            a = aggs[name]
            cells += [fmt_pm(a["learned"], a["learned_std"], ".1f"),
                      f"{a['rel_error'] * 100:.1f} %"]
        rows.append("| " + " | ".join(cells + [f"{next(iter(heads.values()))[name]['gt']:.1f}"])
                    + " |")
    return rows


@pytest.mark.parametrize("stem, rows", [("table1", readme_table1_rows),
                                        ("table3", readme_table3_rows),
                                        ("table2", readme_table2_rows),
                                        ("loss_curves", readme_loss_curves_rows)])
def test_readme_shows_the_committed_rows(stem, rows):
    if not committed(stem):
        pytest.skip(f"results/{stem}.md is not committed yet")
    _, info, _ = load(stem)
    text = README.read_text()
    for line in rows(info):
        assert line in text, f"README's Results section does not show {line!r}"
