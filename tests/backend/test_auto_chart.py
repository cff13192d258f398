"""`rpnn bench chart`'s Auto rungs and the summary's Auto-against-the-best check."""

import csv
import json

import pytest

from rpnn.bench.chart import BUNDLED, at_artist_baseline, auto_against_best
from rpnn.cli import main
from rpnn.neural.catalogue import MODELS


def _rows(label: str, times, flips, **extra) -> list[dict]:
    return [{"scene": "s", "label": label, "spp": 2 ** i, "seconds": t, "flip": f, **extra}
            for i, (t, f) in enumerate(zip(times, flips))]


def test_auto_is_timed_against_the_fastest_other_method_at_its_flip():
    rows = (_rows("path tracer", [1.0, 4.0], [0.2, 0.1]) + _rows("RPNN x", [0.5, 1.0], [0.2, 0.1])
            + _rows("Auto", [1.5, 3.0], [0.2, 0.1], chosen="rpnn x", chosen_samples=1)
            + _rows("Auto + OIDN", [1.0], [0.05], chosen="path_trace", chosen_samples=1))
    result = auto_against_best(rows, "s")
    rungs = result["Auto"]["rungs"]
    assert [g["best"] for g in rungs] == ["RPNN x", "RPNN x"]  # the RPNN reaches both FLIPs first
    assert [g["ratio"] for g in rungs] == pytest.approx([3.0, 3.0])
    assert result["Auto"]["worst_ratio"] == pytest.approx(3.0) and not result["Auto"]["within_tolerance"]
    # No other ladder reaches FLIP 0.05: nothing was faster there.
    assert result["Auto + OIDN"]["rungs"][0]["best"] is None and result["Auto + OIDN"]["within_tolerance"]


def test_a_flat_first_segment_is_not_extrapolated_below_one_sample():
    # The RPNN's FLIP falls slowly from its first rung: extrapolating back to Auto + OIDN's
    # worse FLIP along it would give 1.29 s x (0.091 / 0.0585)^-8.5, about 0.03 s.
    rows = (_rows("RPNN x", [1.29, 5.35], [0.0585, 0.0496])
            + _rows("Auto + OIDN", [1.87], [0.091], chosen="rpnn x", chosen_samples=1))
    rung = auto_against_best(rows, "s")["Auto + OIDN"]["rungs"][0]
    assert rung["best_seconds"] == pytest.approx(1.29)  # the RPNN's 1-spp render: no render is shorter
    assert rung["ratio"] == pytest.approx(1.87 / 1.29)
    # A ladder from 4 spp may be extrapolated back, but to no less than one sample's time.
    rows = _rows("Auto", [4.0], [0.3], chosen="path_trace", chosen_samples=4) + [
        {"scene": "s", "label": "path tracer", "spp": spp, "seconds": t, "flip": f}
        for spp, t, f in ((4, 4.0, 0.1), (16, 16.0, 0.09))]
    assert auto_against_best(rows, "s")["Auto"]["rungs"][0]["best_seconds"] == pytest.approx(1.0)


def test_every_method_is_timed_to_the_flip_of_cycles_oidn_at_16_spp():
    cycles = [{"scene": "s", "label": "Cycles + OIDN", "spp": spp, "seconds": t, "flip": f}
              for spp, t, f in ((4, 3.0, 0.05), (16, 5.0, 0.03))]
    rows = cycles + _rows("RPNN x", [0.5, 1.0], [0.06, 0.03]) + _rows("path tracer", [1.0, 2.0], [0.2, 0.1])
    result = at_artist_baseline(rows, "s")
    assert result["flip"] == 0.03 and result["seconds"] == 5.0  # the 16-spp rung, not the 4-spp one
    assert result["methods"]["RPNN x"]["speedup"] == pytest.approx(5.0)  # reaches 0.03 at 1 s
    assert result["methods"]["path tracer"]["speedup"] is None  # never gets there


@pytest.mark.bench
def test_chart_has_auto_rungs_and_reports_them(tmp_path):
    out = tmp_path / "chart"
    args = ["bench", "chart", "--scenes", str(BUNDLED / "thin.json"), "--resolution", "12",
            "--reference-samples", "32", "--pt-ladder", "1,4", "--rpnn-ladder", "1,2", "--no-cycles",
            "--models", str(MODELS / "rpnn-k5-w64.safetensors"), "--threads", "2", "--out", str(out)]
    assert main(args) == 0
    with open(out / "chart.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["label"] in ("Auto", "Auto + OIDN")]
    assert [(r["label"], r["spp"]) for r in rows] == [("Auto", "1"), ("Auto + OIDN", "1"), ("Auto", "4"),
                                                      ("Auto + OIDN", "4")]
    assert all(r["chosen"] in ("path_trace", "rpnn rpnn-k5-w64") and int(r["chosen_samples"]) >= 1 for r in rows)
    summary = json.loads((out / "chart.json").read_text())["scenes"][0]["auto"]
    assert set(summary) == {"Auto", "Auto + OIDN"}
    assert all(isinstance(a["within_tolerance"], bool) for a in summary.values())
    table = (out / "chart.md").read_text()
    assert "| thin | Auto |" in table
    assert main(["bench", "chart", "--resummarize", "--out", str(out)]) == 0
    assert (out / "chart.md").read_text() == table  # Auto's summary follows from chart.csv alone
