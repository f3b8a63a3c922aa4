"""``correspond`` on symmetric bones keeps left and right; on other bones, the intrinsic map."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from morphvq.config import LandmarkConfig
from morphvq.geometry.synthetic import write_synthetic_dataset
from morphvq.workflow.correspond import correspond_workdir, matcher_from_config
from morphvq.workflow.descriptors import DescriptorSource
from morphvq.workflow.prepare import prepare_folder
from morphvq.workflow.workdir import WorkDir

from ..matching._shapes import symmetric_bone

FAST = LandmarkConfig(zoomout_to=50, zoomout_samples=600, n_jobs=1)
SHIFT = np.array([10.0, -4.0, 2.0])


@pytest.fixture(scope="module")
def skulls(tmp_path_factory):
    """A reference bone and another one as it is and mirrored (so one intrinsic map swaps)."""
    root = tmp_path_factory.mktemp("symmetric")
    meshes = root / "meshes"
    meshes.mkdir()
    rotations = {}
    rest, faces = symmetric_bone(1)
    other, other_faces = symmetric_bone(3)
    for name, vertices, f, seed in (
        ("ref", rest, faces, 2),
        ("direct", other, other_faces, 4),
        ("mirrored", other * [-1.0, 1.0, 1.0], other_faces[:, ::-1], 4),
    ):
        rotation = Rotation.random(random_state=seed).as_matrix()
        rotations[name] = rotation
        mesh = trimesh.Trimesh(vertices @ rotation.T + SHIFT, f, process=False)
        mesh.export(meshes / f"{name}.ply")
    work = root / "work"
    assert not prepare_folder(meshes, work, n_jobs=1).failed
    return work, rotations


def _rest_x(work: WorkDir, name: str, rotations) -> np.ndarray:
    vertices = np.asarray(work.mesh(name).vertices, dtype=np.float64)
    return ((vertices - SHIFT) @ rotations[name])[:, 0]


def test_correspond_keeps_left_and_right_on_symmetric_bones(skulls, tmp_path):
    work_dir, rotations = skulls
    out = correspond_workdir(work_dir, "ref", tmp_path / "maps", config=FAST)
    work = WorkDir(work_dir).load()
    reference_x = _rest_x(work, "ref", rotations)
    index = json.loads((out / "index.json").read_text())
    mirrored = {}
    for target in ("direct", "mirrored"):
        with np.load(out / f"{target}.npz") as stored:
            assert bool(stored["symmetric"]) and bool(stored["refined"])
            assert np.isfinite(float(stored["fit"]))
            mirrored[target] = bool(stored["mirrored"])
            p2p = stored["p2p_to_reference"]
        target_x = _rest_x(work, target, rotations)
        left = target_x > 1.0
        assert np.mean(reference_x[p2p[left]] > 0.0) > 0.95  # a left vertex maps to the left
        assert index["maps"][target]["mirrored"] == mirrored[target]
        assert index["maps"][target]["refined"] is True
    # The two targets have the same intrinsic geometry: exactly one map was mirrored back.
    assert sorted(mirrored.values()) == [False, True]

    intrinsic = correspond_workdir(
        work_dir,
        "ref",
        tmp_path / "intrinsic",
        config=LandmarkConfig(**{**FAST.__dict__, "symmetry": "off"}),
    )
    swapped = []
    for target in ("direct", "mirrored"):
        with np.load(intrinsic / f"{target}.npz") as stored:
            assert not (bool(stored["mirrored"]) or bool(stored["refined"]))
            p2p = stored["p2p_to_reference"]
        left = _rest_x(work, target, rotations) > 1.0
        swapped.append(np.mean(reference_x[p2p[left]] > 0.0) < 0.05)
    assert sum(swapped) == 1  # the intrinsic map swaps sides on one of them


def test_correspond_on_asymmetric_bones_is_the_intrinsic_map(tmp_path):
    dataset = write_synthetic_dataset(tmp_path / "data", 3, n_vertices=1200, random_state=5)
    work_dir = tmp_path / "work"
    assert not prepare_folder(dataset.mesh_dir, work_dir, n_jobs=1).failed
    reference = dataset.names[0]
    out = correspond_workdir(work_dir, reference, tmp_path / "maps", config=FAST)
    work = WorkDir(work_dir).load()
    source = DescriptorSource(work, None)
    matcher = matcher_from_config(FAST)
    ops = work.operators(reference)
    reference_side = matcher.shape(ops, source.get(reference, ops), FAST.random_state)
    index = json.loads((out / "index.json").read_text())
    for target in dataset.names[1:]:
        ops = work.operators(target)
        side = matcher.shape(ops, source.get(target, ops), FAST.random_state)
        _, p2p = matcher.dense_map(reference_side, side)
        with np.load(out / f"{target}.npz") as stored:
            np.testing.assert_array_equal(stored["p2p_to_reference"], p2p.astype(np.int32))
            assert not (bool(stored["symmetric"]) or bool(stored["mirrored"]))
            assert not bool(stored["refined"]) and np.isnan(float(stored["fit"]))
        assert index["maps"][target] == {
            "symmetric": False,
            "mirrored": False,
            "refined": False,
            "fit": None,
        }


def test_semilandmarks_keep_their_side_on_symmetric_bones(skulls, tmp_path):
    """Points sampled on the reference land on the same side of every target (issue 11)."""
    from morphvq.workflow.semilandmarks import semilandmark_workdir

    work_dir, rotations = skulls
    summary = semilandmark_workdir(
        work_dir, "ref", tmp_path / "semi", n_points=60, config=FAST, n_pictures=0
    )
    work = WorkDir(work_dir).load()
    reference = np.asarray(work.mesh("ref").vertices, dtype=np.float64)
    side = ((reference[summary.reference_vertices] - SHIFT) @ rotations["ref"])[:, 0]
    lateral = np.abs(side) > 1.0
    from morphvq.workflow.evaluate import load_predictions

    placed = load_predictions(tmp_path / "semi")
    for target in ("direct", "mirrored"):
        points = placed[target].points[-len(side) :]
        target_x = ((points - SHIFT) @ rotations[target])[:, 0]
        same_side = np.sign(target_x[lateral]) == np.sign(side[lateral])
        assert same_side.mean() > 0.95, (target, same_side.mean())
