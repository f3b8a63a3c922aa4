"""`evaluate`'s report carries the shape space of the predictions when there are enough."""

from __future__ import annotations

import logging
import shutil

from morphvq.geometry.synthetic import write_synthetic_dataset
from morphvq.workflow.evaluate import evaluate_folder


def test_report_links_the_shape_space(tmp_path):
    data = write_synthetic_dataset(tmp_path / "data", 4, n_vertices=500, random_state=1)
    summary = evaluate_folder(data.landmark_dir, data.landmark_dir, tmp_path / "report")
    space = tmp_path / "report" / "shape_space"
    assert (space / "index.html").exists() and (space / "pc_scores.csv").exists()
    assert len((space / "pc_scores.csv").read_text().splitlines()) == 1 + 4
    html = summary.report_html.read_text()
    assert 'href="shape_space/index.html"' in html
    assert "shape_space/pc_scatter.png" in html or "pc_scatter" in html
    assert "(shape_space/index.html)" in (tmp_path / "report" / "report.md").read_text()


def test_two_specimens_skip_the_shape_space_with_a_log_line(tmp_path, caplog):
    data = write_synthetic_dataset(tmp_path / "data", 2, n_vertices=500, random_state=1)
    few = tmp_path / "few"
    shutil.copytree(data.landmark_dir, few)
    with caplog.at_level(logging.INFO, logger="morphvq.workflow.evaluate"):
        summary = evaluate_folder(few, data.landmark_dir, tmp_path / "report")
    assert "shape space skipped" in caplog.text
    assert not (tmp_path / "report" / "shape_space").exists()
    assert "shape_space/index.html" not in summary.report_html.read_text()
