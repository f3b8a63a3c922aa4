"""Semilandmarks: evenly spaced points on the reference, carried onto every target's surface."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from morphvq.cli.main import main
from morphvq.config import LandmarkConfig
from morphvq.executor import ProcessExecutor, SerialExecutor
from morphvq.geometry.synthetic import make_specimen, write_synthetic_dataset
from morphvq.io.landmark_tables import read_landmark_csv_columns, read_tps
from morphvq.io.landmarks import read_landmarks
from morphvq.matching.surface import MeshSurface
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.semilandmarks import (
    CurvePart,
    carry_points,
    curve_sliders,
    farthest_point_sampling,
    resample_polyline,
    semilandmark_workdir,
    sliders_for_curves,
    surface_median,
)


@pytest.fixture(scope="module")
def specimen():
    return make_specimen(0, n_vertices=1200, random_state=3, pose=False)


def _mean_edge(vertices, faces):
    edges = vertices[faces] - vertices[np.roll(faces, 1, axis=1)]
    return float(np.linalg.norm(edges, axis=2).mean())


def test_farthest_point_sampling_spreads_points_evenly(specimen):
    vertices = specimen.vertices
    chosen = farthest_point_sampling(vertices, 60)
    assert len(set(chosen.tolist())) == 60
    np.testing.assert_array_equal(chosen, farthest_point_sampling(vertices, 60))
    # The greedy rule guarantees: no two points closer than the farthest any vertex lies from
    # its nearest point (separation >= covering radius).
    points = vertices[chosen]
    separation = np.sort(cKDTree(points).query(points, k=2)[0][:, 1])[0]
    covering = cKDTree(points).query(vertices)[0].max()
    assert separation >= covering - 1e-12
    with pytest.raises(ValueError, match="between 1 and 1"):
        farthest_point_sampling(vertices[:1], 2)


def test_carry_points_follows_a_rigid_motion_onto_the_surface(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    angle = np.radians(40.0)
    rotation = np.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1.0]]
    )
    moved = vertices @ rotation.T + [5.0, -2.0, 1.0]
    chosen = farthest_point_sampling(vertices, 40)
    carried = carry_points(vertices, chosen, lambda rows: rows, moved, faces)
    np.testing.assert_allclose(carried, moved[chosen], atol=1e-9)


def test_carry_points_lands_on_the_surface_between_vertices(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    stretched = vertices * [1.15, 0.9, 1.0]  # no similarity fits exactly
    chosen = farthest_point_sampling(vertices, 40)
    carried = carry_points(vertices, chosen, lambda rows: rows, stretched, faces)
    edge = _mean_edge(stretched, faces)
    assert np.linalg.norm(carried - stretched[chosen], axis=1).max() < 0.5 * edge
    _, _, distance = MeshSurface(stretched, faces).project(carried)
    assert distance.max() < 1e-9
    # Not only vertices: points land between them (barycentric placement).
    assert np.median(cKDTree(stretched).query(carried)[0]) > 1e-3 * edge


def test_carry_points_ignores_one_stray_match(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    chosen = farthest_point_sampling(vertices, 20)
    far = int(np.argmax(np.linalg.norm(vertices - vertices[chosen[0]], axis=1)))

    def images(rows):
        out = rows.copy()
        out[1] = far  # the second neighbour of the first point matches the far side
        return out

    carried = carry_points(vertices, chosen, images, vertices, faces)
    np.testing.assert_allclose(carried, vertices[chosen], atol=1e-9)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    root = tmp_path_factory.mktemp("semi")
    data = write_synthetic_dataset(root / "data", 3, n_vertices=1200, random_state=3)
    prepare_folder(data.mesh_dir, root / "work", n_jobs=1)
    return root / "work", data


def test_semilandmarks_written_on_every_surface(work, tmp_path):
    from morphvq.workflow.workdir import WorkDir

    work_dir, data = work
    reference = data.names[0]
    summary = semilandmark_workdir(work_dir, reference, tmp_path / "semi", n_points=30)
    prepared = WorkDir(work_dir).load()
    assert summary.specimens[0] == reference and len(summary.specimens) == 3
    for name in data.names:
        landmarks = read_landmarks(tmp_path / "semi" / "mrk" / f"{name}.mrk.json")
        assert landmarks.labels == tuple(f"S{i}" for i in range(1, 31))
        assert landmarks.is_semilandmark.all()
        mesh = prepared.mesh(name)
        _, _, distance = MeshSurface(mesh.vertices, mesh.faces).project(landmarks.points)
        assert distance.max() < 1e-6
    ref_mesh = prepared.mesh(reference)
    ref_points = read_landmarks(tmp_path / "semi" / "mrk" / f"{reference}.mrk.json").points
    np.testing.assert_allclose(ref_points, ref_mesh.vertices[summary.reference_vertices])
    index = json.loads((tmp_path / "semi" / "semilandmarks.json").read_text())
    assert index["n_points"] == 30 and index["descriptors"] == "wks"
    assert index["seconds_per_specimen"] > 0


def test_fixed_landmarks_come_first_and_cli_runs(work, tmp_path):
    work_dir, data = work
    out = tmp_path / "merged"
    code = main(
        [
            "semilandmarks",
            str(work_dir),
            "--descriptors",
            "wks",
            "--reference",
            data.names[0],
            "--out",
            str(out),
            "--points",
            "12",
            "--fixed",
            str(data.landmark_dir),
            "--jobs",
            "1",
            "-q",
        ]
    )
    assert code == 0
    merged = read_landmarks(out / "mrk" / f"{data.names[1]}.mrk.json")
    assert len(merged) == 13 + 12
    assert merged.is_semilandmark.tolist() == [False] * 13 + [True] * 12
    assert main(["semilandmarks", str(work_dir), "--descriptors", "wks", "--reference", "nope",
                 "--out", str(out)]) == 2  # fmt: skip
    assert main(["semilandmarks", str(work_dir), "--descriptors", "wks", "--reference",
                 data.names[0], "--out", str(out), "--points", "0"]) == 2  # fmt: skip

    # TPS for geomorph: every specimen, fixed landmarks first, then the semilandmarks.
    tps = read_tps(out / "tables" / "landmarks.tps")
    assert sorted(tps) == sorted(data.names)
    np.testing.assert_allclose(tps[data.names[1]].points, merged.points)
    sliders = (out / "tables" / "surface_sliders.txt").read_text().split()
    assert [int(v) for v in sliders] == list(range(14, 26))  # 1-based, after 13 fixed
    assert not (out / "tables" / "curveslide.csv").exists()
    assert not list(out.glob("*.mrk.json"))  # SlicerMorph GPA's filter sees only mrk/
    assert {p.name for p in (out / "mrk").iterdir()} == {f"{n}.mrk.json" for n in data.names}
    assert not (out / "tps").exists() and not (out / "semilandmarks.csv").exists()


def test_curve_sliders_and_resampling():
    np.testing.assert_array_equal(curve_sliders(2, 4), [[3, 4, 5], [4, 5, 6]])
    np.testing.assert_array_equal(
        curve_sliders(0, 3, closed=True), [[3, 1, 2], [1, 2, 3], [2, 3, 1]]
    )
    line = np.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0]])
    np.testing.assert_allclose(resample_polyline(line, 4)[:, 0], [0, 1, 2, 3])
    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    np.testing.assert_allclose(resample_polyline(square, 8, closed=True)[1], [0.5, 0, 0])


def test_surface_median_ignores_one_far_estimate(specimen):
    vertices, faces = specimen.vertices, specimen.faces
    chosen = farthest_point_sampling(vertices, 10)
    truth = vertices[chosen]
    far = vertices[farthest_point_sampling(vertices, 10, start=int(chosen[-1]))]
    combined, spread = surface_median(np.stack([truth, truth, far]), vertices, faces)
    np.testing.assert_allclose(combined, truth, atol=1e-9)
    np.testing.assert_allclose(spread, 0.0, atol=1e-9)  # median of (0, 0, far)
    _, alone = surface_median(truth[None], vertices, faces)
    assert np.isnan(alone).all()


FAST = LandmarkConfig(zoomout_to=40, zoomout_samples=300)  # a coarser map: faster tests


def _write_curve(path, points, kind="Curve"):
    markup = {
        "type": kind,
        "coordinateSystem": "LPS",
        "controlPoints": [{"label": str(i), "position": p} for i, p in enumerate(points.tolist())],
    }
    path.write_text(json.dumps({"markups": [markup]}))
    return path


def test_curve_points_give_curveslide_rows(work, tmp_path):
    from morphvq.workflow.workdir import WorkDir

    work_dir, data = work
    reference = data.names[0]
    mesh = WorkDir(work_dir).load().mesh(reference)
    control = mesh.vertices[farthest_point_sampling(mesh.vertices, 3)]
    curve = _write_curve(tmp_path / "curve.mrk.json", control)
    out = tmp_path / "curve_out"
    summary = semilandmark_workdir(
        work_dir,
        reference,
        out,
        n_points=9,
        curve=curve,
        fixed_dir=data.landmark_dir,
        config=FAST,
        n_pictures=1,
        executor=SerialExecutor(),
    )
    assert summary.kind == "curve"
    rows = (out / "tables" / "curveslide.csv").read_text().splitlines()
    assert rows[0] == "before,slider,after"
    table = np.array([[int(v) for v in row.split(",")] for row in rows[1:]])
    # 13 fixed landmarks, then 9 curve points 14..22; the two ends do not slide.
    np.testing.assert_array_equal(table[:, 1], np.arange(15, 22))
    np.testing.assert_array_equal(table[:, 0] + 1, table[:, 1])
    np.testing.assert_array_equal(table[:, 2] - 1, table[:, 1])
    tps = read_tps(out / "tables" / "landmarks.tps")
    assert all(len(v) == 13 + 9 for v in tps.values())
    on_reference = tps[reference].points[13:]
    np.testing.assert_allclose(on_reference[0], control[0], atol=1e-9)
    np.testing.assert_allclose(on_reference[-1], control[-1], atol=1e-9)
    assert not (out / "tables" / "surface_sliders.txt").exists()


def test_several_references_combine_with_a_spread(work, tmp_path):
    work_dir, data = work
    out = tmp_path / "multi"
    summary = semilandmark_workdir(
        work_dir, list(data.names[:2]), out, n_points=25, config=FAST, executor=SerialExecutor()
    )
    assert summary.references == tuple(data.names[:2])
    index = json.loads((out / "semilandmarks.json").read_text())
    assert index["references"] == list(data.names[:2])
    target = data.names[2]
    spread = np.array(index["spread_mm"][target], dtype=float)
    assert spread.shape == (25,) and np.isfinite(spread).all() and (spread >= 0).all()
    assert index["spread_mm_median"] is not None
    columns = read_landmark_csv_columns(out / "tables" / "semilandmarks.csv")
    assert columns["spread_mm"].shape == (3, 25)
    # The combined point is on the target's surface.
    from morphvq.workflow.workdir import WorkDir

    mesh = WorkDir(work_dir).load().mesh(target)
    points = read_landmarks(out / "mrk" / f"{target}.mrk.json").points
    _, _, distance = MeshSurface(mesh.vertices, mesh.faces).project(points)
    assert distance.max() < 1e-6
    html = (out / "index.html").read_text()
    assert "figures/semilandmarks_" in html
    for name in data.names:
        assert (out / "figures" / f"semilandmarks_{name}.png").stat().st_size > 1000
    # `shape-space` reads a semilandmarks folder (its mrk/ subfolder).
    from morphvq.workflow.shape_space import shape_space_folder

    assert shape_space_folder(out, tmp_path / "report").fit.mean.shape == (25, 3)


def test_sliders_for_several_curves_stay_within_each_curve():
    curves = [CurvePart("a", 4), CurvePart("b", 3, closed=True), CurvePart("c", 2)]
    np.testing.assert_array_equal(
        sliders_for_curves(2, curves),
        [[3, 4, 5], [4, 5, 6], [9, 7, 8], [7, 8, 9], [8, 9, 7]],  # "c" has no inner point
    )
    np.testing.assert_array_equal(sliders_for_curves(2, curves[:1]), curve_sliders(2, 4))


def _results(out):
    """Every per-specimen result file's modification time, by name."""
    return {p.name: p.stat().st_mtime_ns for p in sorted((out / "targets").glob("*.npz"))}


class _CountingExecutor(SerialExecutor):
    """A serial executor that records which specimens it was given."""

    def __init__(self):
        self.items = []

    def map_unordered(self, task, items, shared=None):
        items = list(items)
        self.items.extend(items)
        yield from super().map_unordered(task, items, shared)


def test_serial_and_processes_give_identical_semilandmarks(work, tmp_path):
    work_dir, data = work
    references = list(data.names[:2])
    runs = {}
    for name, executor in (("serial", SerialExecutor()), ("processes", ProcessExecutor(2))):
        out = tmp_path / name
        with executor:
            semilandmark_workdir(
                work_dir, references, out, n_points=20, config=FAST, n_pictures=1, executor=executor
            )
        runs[name] = out
    serial, processes = runs["serial"], runs["processes"]
    assert (
        sorted(_results(serial))
        == sorted(_results(processes))
        == sorted(f"{n}.npz" for n in data.names)
    )
    for name in data.names:
        a = read_landmarks(serial / "mrk" / f"{name}.mrk.json").points
        b = read_landmarks(processes / "mrk" / f"{name}.mrk.json").points
        assert np.array_equal(a, b), name
        with np.load(serial / "targets" / f"{name}.npz") as x:
            with np.load(processes / "targets" / f"{name}.npz") as y:
                assert np.array_equal(x["points"], y["points"])
                assert np.array_equal(x["spread"], y["spread"], equal_nan=True)
    tables = ("landmarks.tps", "semilandmarks.csv")
    for table in tables:
        assert (serial / "tables" / table).read_text() == (processes / "tables" / table).read_text()
    assert json.loads((processes / "semilandmarks.json").read_text())["executor"].startswith(
        "processes"
    )


def test_a_rerun_resumes_and_recomputes_only_what_is_missing(work, tmp_path):
    work_dir, data = work
    out = tmp_path / "resume"
    references = list(data.names[:2])

    def run():
        executor = _CountingExecutor()
        summary = semilandmark_workdir(
            work_dir, references, out, n_points=15, config=FAST, n_pictures=1, executor=executor
        )
        return summary, executor.items

    first, computed = run()
    assert sorted(computed) == sorted(data.names) and first.reused == ()
    written = _results(out)
    tps = (out / "tables" / "landmarks.tps").read_text()

    again, computed = run()
    assert computed == [] and sorted(again.reused) == sorted(data.names)
    assert _results(out) == written  # nothing rewritten
    assert (out / "tables" / "landmarks.tps").read_text() == tps
    assert json.loads((out / "semilandmarks.json").read_text())["reused_specimens"] == 3
    assert again.seconds_per_specimen == first.seconds_per_specimen  # from the stored results

    victim = data.names[2]
    (out / "targets" / f"{victim}.npz").unlink()
    (out / "mrk" / f"{victim}.mrk.json").unlink()
    _, computed = run()
    assert computed == [victim]
    now = _results(out)
    assert {k: v for k, v in now.items() if k != f"{victim}.npz"} == {
        k: v for k, v in written.items() if k != f"{victim}.npz"
    }
    assert f"{victim}.npz" in now
    assert (out / "tables" / "landmarks.tps").read_text() == tps  # the same points again
    assert (out / "mrk" / f"{victim}.mrk.json").is_file()

    # Other settings (here: another point count) make every stored result stale.
    counting = _CountingExecutor()
    semilandmark_workdir(
        work_dir, references, out, n_points=16, config=FAST, n_pictures=1, executor=counting
    )
    assert sorted(counting.items) == sorted(data.names)
    assert all(len(v) == 16 for v in read_tps(out / "tables" / "landmarks.tps").values())


def test_several_curves_concatenate_and_slide_separately(work, tmp_path):
    from morphvq.workflow.workdir import WorkDir

    work_dir, data = work
    reference = data.names[0]
    mesh = WorkDir(work_dir).load().mesh(reference)
    chosen = farthest_point_sampling(mesh.vertices, 6)
    first = _write_curve(tmp_path / "first.mrk.json", mesh.vertices[chosen[:3]])
    second = _write_curve(tmp_path / "second.mrk.json", mesh.vertices[chosen[3:]], "ClosedCurve")
    out = tmp_path / "two_curves"
    argv = ["semilandmarks", str(work_dir), "--descriptors", "wks", "--reference", reference,
            "--out", str(out), "--points", "7", "--curve", str(first), str(second),
            "--fixed", str(data.landmark_dir), "--jobs", "1", "--pictures", "1", "-q"]  # fmt: skip
    assert main(argv) == 0
    n_fixed = 13
    tps = read_tps(out / "tables" / "landmarks.tps")
    assert all(len(v) == n_fixed + 2 * 7 for v in tps.values())
    np.testing.assert_allclose(tps[reference].points[n_fixed], mesh.vertices[chosen[0]], atol=1e-9)
    np.testing.assert_allclose(
        tps[reference].points[n_fixed + 7], mesh.vertices[chosen[3]], atol=1e-9
    )
    rows = (out / "tables" / "curveslide.csv").read_text().splitlines()
    assert rows[0] == "before,slider,after"
    table = np.array([[int(v) for v in row.split(",")] for row in rows[1:]])
    open_curve = np.arange(n_fixed + 1, n_fixed + 8)  # 14..20, ends fixed
    closed_curve = np.arange(n_fixed + 8, n_fixed + 15)  # 21..27, every point slides
    np.testing.assert_array_equal(table[:, 1], [*open_curve[1:-1], *closed_curve])
    for before, slider, after in table:
        curve = open_curve if slider in open_curve else closed_curve
        assert before in curve and after in curve, (before, slider, after)  # never crosses
    index = json.loads((out / "semilandmarks.json").read_text())
    assert index["n_points"] == 14 and index["curve_file"] == [str(first), str(second)]
    assert index["closed_curve"] == [False, True]
    assert [(c["first"], c["last"]) for c in index["curves"]] == [(1, 7), (8, 14)]
    labels = read_landmarks(out / "mrk" / f"{data.names[1]}.mrk.json").labels[n_fixed:]
    assert labels == tuple(f"S{i}" for i in range(1, 15))


def test_semilandmarks_cli_takes_jobs_cluster_and_device():
    from morphvq.cli.main import build_parser

    verb = build_parser()._subparsers._group_actions[0].choices["semilandmarks"]
    given = {flag for action in verb._actions for flag in action.option_strings}
    assert {"--jobs", "--cluster", "--device", "--curve"} <= given
    args = verb.parse_args(["w", "--descriptors", "wks", "--reference", "a", "--out", "o",
                            "--curve", "x.json", "y.json", "--device", "cpu"])  # fmt: skip
    assert [str(c) for c in args.curve] == ["x.json", "y.json"] and args.device == "cpu"
    assert args.jobs == -1 and args.cluster is None


def test_the_output_folder_is_locked_while_a_run_writes(work, tmp_path):
    from morphvq.atomic import folder_lock
    from morphvq.errors import ConfigError

    work_dir, data = work
    out = tmp_path / "locked"
    with folder_lock(out), pytest.raises(ConfigError, match="in use"):
        semilandmark_workdir(work_dir, data.names[0], out, n_points=5, executor=SerialExecutor())
    assert not (out / "targets").exists()
