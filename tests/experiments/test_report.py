"""bench report: statistics of a results.csv (analytical values, property tests, errors)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.cli import main
from continuum_wrench.errors import DataFileError
from continuum_wrench.experiments.report import (
    COLUMNS,
    ResultRow,
    error_stats,
    parse_results,
    report_markdown,
    results_csv,
)

HEADER = (
    "config,load_g,fx_applied_g,fy_applied_g,fz_applied_g,mx_applied_mNm,my_applied_mNm,"
    "mz_applied_mNm,fx_sensed_g,fy_sensed_g,fz_sensed_g,mx_sensed_mNm,my_sensed_mNm,"
    "mz_sensed_mNm"
)


def test_columns_are_the_contract():
    assert ",".join(COLUMNS) == HEADER


def _rows() -> list[ResultRow]:
    return [
        ResultRow("C1", 15, (0, 0, -15, 1, 2, 0), (1, 0, -15, 1, 2, 1)),
        ResultRow("C1", 25, (0, 0, -25, 1, 2, 0), (0, -1, -25, 1, 4, 0)),
        ResultRow("C2", 15, (0, 0, -15, 0, 0, 0), (0, 0, -13, 0, 0, -3)),
    ]


def test_statistics_by_hand():
    s = error_stats(_rows())
    fe = np.array([1, 0, 0, 0, -1, 0, 0, 0, 2.0])
    me = np.array([0, 0, 1, 0, 2, 0, 0, 0, -3.0])
    assert s["n_rows"] == 3
    assert s["force"]["mean_g"] == pytest.approx(fe.mean())
    assert s["force"]["std_g"] == pytest.approx(fe.std(ddof=1))
    assert s["force"]["rms_g"] == pytest.approx(np.sqrt(np.mean(fe**2)))
    assert s["force"]["max_abs_g"] == 2.0
    assert s["moment"]["mean_mNm"] == pytest.approx(me.mean())
    assert s["moment"]["std_mNm"] == pytest.approx(me.std(ddof=1))
    assert s["components"]["fz"]["mean_g"] == pytest.approx(2 / 3)
    assert s["components"]["mz"]["max_abs_mNm"] == 3.0
    assert list(s["configs"]) == ["C1", "C2"]
    assert s["configs"]["C2"]["n_rows"] == 1
    assert s["configs"]["C2"]["force"]["std_g"] == pytest.approx(np.std([0, 0, 2.0], ddof=1))


def test_outlier_flagged():
    rows = [ResultRow("C1", 15, (0,) * 6, (0.1 * ((i % 3) - 1), 0, 0, 0, 0, 0)) for i in range(30)]
    rows.append(ResultRow("C2", 45, (0,) * 6, (0, 0, 5.0, 0, 0, 0)))
    s = error_stats(rows)
    assert [(o["row"], o["component"]) for o in s["outliers"]] == [(31, "fz")]


@given(
    st.lists(
        st.lists(st.floats(-50, 50, allow_nan=False), min_size=12, max_size=12),
        min_size=2,
        max_size=12,
    )
)
def test_csv_round_trip_and_numpy_agreement(values):
    rows = [
        ResultRow(f"C{i % 3}", 25.0, tuple(v[:6]), tuple(v[6:]))  # type: ignore[arg-type]
        for i, v in enumerate(values)
    ]
    back = parse_results(results_csv(rows))
    s = error_stats(back)
    err = np.array([np.subtract(v[6:], v[:6]) for v in values])
    assert s["force"]["mean_g"] == pytest.approx(err[:, :3].mean(), abs=1e-5)
    assert s["moment"]["std_mNm"] == pytest.approx(err[:, 3:].std(ddof=1), abs=1e-5)
    assert s["force"]["max_abs_g"] == pytest.approx(np.abs(err[:, :3]).max(), abs=1e-5)


def test_markdown_has_table_and_stats():
    """The table rows and the statistics are _rows()'s, by hand (as in test_statistics_by_hand:
    force errors 1, 0, 0, 0, -1, 0, 0, 0, 2 g; moment errors 0, 0, 1, 0, 2, 0, 0, 0, -3 mN m)."""
    text = report_markdown(_rows()).splitlines()
    assert "## Applied and sensed wrench (as the paper's Table III)" in text
    assert (
        "| C2 | 15 | +0.00, +0.00, -15.00 | +0.00, +0.00, -13.00 | +0.00, +0.00, +0.00 "
        "| +0.00, +0.00, -3.00 |" in text
    )
    assert "| | mean | std (ddof 1) | RMS | max abs | n |" in text
    assert "| force (g) | 0.22 | 0.83 | 0.82 | 2.00 | 9 |" in text
    assert "| moment (mN m) | 0.00 | 1.32 | 1.25 | 3.00 | 9 |" in text
    assert "| mz (mN m) | -0.67 | 2.08 | 1.83 | 3.00 |" in text
    assert "| C2 | 1 | 0.67 | 1.15 | -1.00 | 1.73 |" in text  # errors (0, 0, 2) g, (0, 0, -3)


def test_missing_column_named():
    bad = HEADER.replace(",my_sensed_mNm", "")
    with pytest.raises(DataFileError, match="my_sensed_mNm"):
        parse_results(bad + "\n")


def test_bad_cell_names_line_and_column():
    good = "C1,15,0,0,-15,0,0,0,0,0,-15,0,0,0"
    bad = "C1,25,0,0,-25,0,zero,0,0,0,-25,0,0,0"
    with pytest.raises(DataFileError, match=r"line 3, column 'my_applied_mNm'.*'zero'"):
        parse_results("\n".join([HEADER, good, bad]))


def test_cli_json_and_exit_status(tmp_path, capsys):
    path = tmp_path / "results.csv"
    path.write_text(results_csv(_rows()))
    assert main(["bench", "report", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == json.loads(json.dumps(error_stats(_rows())))  # the statistics, as JSON
    fe = np.array([1, 0, 0, 0, -1, 0, 0, 0, 2.0])  # by hand, as in test_statistics_by_hand
    assert out["n_rows"] == 3 and out["force"]["n"] == 9
    assert out["force"]["mean_g"] == pytest.approx(fe.mean())
    assert out["force"]["std_g"] == pytest.approx(fe.std(ddof=1))
    assert out["moment"]["max_abs_mNm"] == 3.0
    assert main(["bench", "report", str(path)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0] == "3 rows, 2 configuration(s)"
    assert text[1] == "force  error: mean +0.222 g, std +0.833 g, RMS +0.816 g, max |e| +2.000 g"
    assert text[2] == (
        "moment error: mean +0.000 mN m, std +1.323 mN m, RMS +1.247 mN m, max |e| +3.000 mN m"
    )
    path.write_text(HEADER + "\nC1,15,0,0,-15,0,0,0,0,0,,0,0,0\n")
    assert main(["bench", "report", str(path)]) == 2
    err = capsys.readouterr().err
    assert "line 2" in err and "fz_sensed_g" in err
