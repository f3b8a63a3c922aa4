"""The report bundle: Markdown, HTML with working image links, JSON, CSV; flags are visible."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from morphvq.atomic import write_bytes_atomic
from morphvq.errors import LandmarkError
from morphvq.evaluation import evaluate_sets, write_report
from morphvq.io.landmarks import LandmarkSet

LABELS = ("1", "2", "3")


@pytest.fixture()
def results():
    rng = np.random.default_rng(0)
    truth = {f"s{k}": LandmarkSet(points=rng.normal(size=(3, 3)), labels=LABELS) for k in range(4)}
    ours = {k: v.with_points(v.points + 0.1) for k, v in truth.items()}
    other = {k: v.with_points(v.points - 0.2) for k, v in list(truth.items())[:3]}
    return {
        "ours": evaluate_sets(ours, truth, method="ours"),
        "MALPACA": evaluate_sets(other, truth, method="MALPACA"),
    }


def _tiny_png(path):
    # A real 1x1 PNG, written without matplotlib.
    data = bytes.fromhex(
        "89504e470d0a1a0a0000000d49484452000000010000000108060000001f15c489"
        "0000000d4944415478da63f8cfc0f01f0005000201a2dd1c660000000049454e44ae426082"
    )
    return write_bytes_atomic(path, data)


def test_report_writes_all_files_and_links_images(tmp_path, results):
    outside = _tiny_png(tmp_path / "elsewhere" / "box.png")
    inside = _tiny_png(tmp_path / "report" / "pictures" / "overlay.png")
    uncertainty = {
        "s0": np.array([0.1, 0.5, 0.1]),
        "s1": np.array([0.1, 0.1, 0.1]),
        "new": np.array([0.9, 0.1, np.nan]),  # unlabelled specimen: no ground truth
    }
    html_path = write_report(
        tmp_path / "report",
        results,
        uncertainty=uncertainty,
        flags={"s2": ["3"], "s3": np.array([True, False, False])},
        uncertainty_threshold_mm=0.4,
        pictures={"Boxplot": outside, "Overlay": inside},
    )
    report = tmp_path / "report"
    assert html_path == report / "report.html"
    for name in ("report.md", "report.html", "metrics.json", "per_specimen_rmse.csv",
                 "uncertainty.csv"):  # fmt: skip
        assert (report / name).stat().st_size > 0
    page = html_path.read_text()
    sources = re.findall(r'<img src="([^"]+)"', page)
    assert sources == ["figures/box.png", "pictures/overlay.png"]
    assert all((report / src).is_file() for src in sources)
    markdown = (report / "report.md").read_text()
    assert "](figures/box.png)" in markdown

    # Table 1 on the common specimens: ours 0.1 per axis -> RMSE 0.1, MALPACA 0.2.
    assert "| ours | 3 | 0.100 | 0.100 | 0.100 | 0.100 |" in markdown
    assert "| MALPACA | 3 | 0.200 | 0.200 | 0.200 | 0.200 |" in markdown
    assert "s3" in markdown and "left out of Table 1" in markdown

    metrics = json.loads((report / "metrics.json").read_text())
    # a NaN spread (unknown uncertainty) is flagged too
    assert metrics["flags"] == {"new": ["1", "3"], "s0": ["2"], "s2": ["3"], "s3": ["1"]}
    assert metrics["uncertainty_mm"]["new"][2] is None
    assert metrics["methods"]["ours"]["mean_rmse_mm"] == pytest.approx(0.1)
    assert metrics["comparison"]["specimen_ids"] == ["s0", "s1", "s2"]

    # Flagged landmarks are highlighted in the HTML and marked in the Markdown.
    assert page.count('class="flag"') >= 4
    assert "\u2691 new" in markdown
    with open(report / "per_specimen_rmse.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 4 + 3
    assert {r["specimen"]: r["flagged"] for r in rows if r["method"] == "ours"}["s0"] == "LM2"


def test_report_without_extras(tmp_path, results):
    write_report(tmp_path, {"ours": results["ours"]})
    assert (tmp_path / "report.html").is_file()
    assert not (tmp_path / "uncertainty.csv").exists()
    assert "No specimen or landmark is flagged" in (tmp_path / "report.md").read_text()


def test_report_rejects_bad_inputs(tmp_path, results):
    with pytest.raises(LandmarkError, match="one spread per landmark"):
        write_report(tmp_path, results, uncertainty={"s0": np.zeros(2)})
    with pytest.raises(LandmarkError, match="unknown landmark label"):
        write_report(tmp_path, results, flags={"s0": ["LM99"]})
    with pytest.raises(FileNotFoundError, match="render it first"):
        write_report(tmp_path, results, pictures={"x": tmp_path / "missing.png"})
