"""Specimen ids from file names and mesh/landmark pairing."""

from __future__ import annotations

from pathlib import Path

import pytest

from morphvq.errors import LandmarkError, MeshError, MorphvqError
from morphvq.io import (
    Pairing,
    find_landmark_files,
    find_meshes,
    pair_specimens,
    specimen_id,
)


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("152_10_Model.ply", "152_10"),
        ("152_10_Landmarks_GT.fcsv", "152_10"),
        ("152_10_Landmarks_MALPACA_EST.fcsv", "152_10"),
        ("152_10_landmarks.mrk.json", "152_10"),
        ("A12_LM.MRK.JSON", "A12"),
        ("skull_MESH.obj", "skull"),
        ("skull_gt.json", "skull"),
        ("plain.vtk", "plain"),
        ("_Model.ply", "_Model"),
        ("dir/sub/x_Model_v2.ply", "x_Model_v2"),
    ],
)
def test_specimen_id(name, expected):
    assert specimen_id(name) == expected


def test_specimen_id_pattern():
    assert specimen_id("scan-0042-final.ply", pattern=r"scan-(\d+)") == "0042"
    assert specimen_id("x_17_y.fcsv", pattern=r"(?P<prefix>x)_(?P<id>\d+)") == "17"
    with pytest.raises(MorphvqError, match="does not match the specimen id pattern"):
        specimen_id("other.ply", pattern=r"scan-(\d+)")
    with pytest.raises(MorphvqError, match="has no group"):
        specimen_id("scan-1.ply", pattern=r"scan-\d+")
    with pytest.raises(MorphvqError, match="not a valid regex"):
        specimen_id("scan-1.ply", pattern=r"scan-(")


def _touch(folder: Path, *names: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_text("")


def test_find_and_pair(tmp_path):
    _touch(
        tmp_path / "m", "a_Model.ply", "b_Model.PLY", "c.obj", ".a_Model.ply.tmp.ply", "notes.txt"
    )
    _touch(tmp_path / "l", "a_Landmarks_GT.fcsv", "b.mrk.json", "d_LM.fcsv")
    meshes = find_meshes(tmp_path / "m")
    landmarks = find_landmark_files(tmp_path / "l")
    assert list(meshes) == ["a", "b", "c"]
    pairing = pair_specimens(meshes, landmarks)
    assert isinstance(pairing, Pairing)
    assert pairing.paired["a"] == (tmp_path / "m/a_Model.ply", tmp_path / "l/a_Landmarks_GT.fcsv")
    assert list(pairing.paired) == ["a", "b"]
    assert pairing.meshes_only == {"c": tmp_path / "m/c.obj"}
    assert pairing.landmarks_only == {"d": tmp_path / "l/d_LM.fcsv"}


def test_duplicate_ids_name_both_files(tmp_path):
    _touch(tmp_path, "a_Model.ply", "a_mesh.obj", "a_GT.fcsv", "a_LM.fcsv")
    with pytest.raises(
        MeshError, match=r"a_Model\.ply and .*a_mesh\.obj both map to specimen id 'a'"
    ):
        find_meshes(tmp_path)
    with pytest.raises(LandmarkError, match=r"a_GT\.fcsv and .*a_LM\.fcsv both map"):
        find_landmark_files(tmp_path)


def test_missing_folder(tmp_path):
    with pytest.raises(MeshError, match="mesh folder not found"):
        find_meshes(tmp_path / "absent")
    with pytest.raises(LandmarkError, match="landmark folder not found"):
        find_landmark_files(tmp_path / "absent")


@pytest.mark.realdata
def test_real_folder_pairing(mandible_dir):
    test103 = mandible_dir / "test103"
    meshes = find_meshes(test103 / "meshes")
    assert len(meshes) == 103
    pairing = pair_specimens(meshes, find_landmark_files(test103 / "landmarks"))
    assert len(pairing.paired) == 63
    assert len(pairing.meshes_only) == 40
    assert pairing.landmarks_only == {}
    malpaca = pair_specimens(meshes, find_landmark_files(test103 / "malpaca"))
    assert malpaca.paired.keys() == pairing.paired.keys()


def test_every_skipped_entry_is_said_with_its_reason(tmp_path, caplog):
    import logging
    import os

    from morphvq.io.specimens import find_meshes

    (tmp_path / "a.ply").write_text("ply")
    (tmp_path / "scene.glb").write_bytes(b"glTF")
    os.symlink(tmp_path / "missing.ply", tmp_path / "broken.ply")
    os.symlink(tmp_path / "loop2.ply", tmp_path / "loop1.ply")
    os.symlink(tmp_path / "loop1.ply", tmp_path / "loop2.ply")
    os.mkfifo(tmp_path / "pipe.ply")
    with caplog.at_level(logging.WARNING):
        found = find_meshes(tmp_path)
    assert list(found) == ["a"]
    text = "\n".join(caplog.messages)
    assert "scene.glb: skipped, not a mesh file" in text
    assert "broken.ply: skipped, a broken symbolic link" in text
    assert "loop1.ply: skipped" in text and "loop2.ply: skipped" in text
    assert "pipe.ply: skipped, not a regular file" in text
