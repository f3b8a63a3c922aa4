"""One registry per kind: a method registered once is known to config, CLI and the code."""

from __future__ import annotations

import numpy as np
import pytest

from morphvq.cli.main import build_parser
from morphvq.config import LandmarkConfig
from morphvq.errors import ConfigError
from morphvq.io.meshes import MESH_FORMATS, MeshFormat, read_mesh, write_mesh
from morphvq.io.specimens import find_meshes
from morphvq.matching.combine import COMBINERS, combine_estimates
from morphvq.matching.transfer import TRANSFERS
from morphvq.registry import Registry


def test_registry_lists_checks_and_refuses_duplicates():
    registry = Registry("colour")
    registry.register("red", "warm", value=1)

    @registry.register("blue", "cold")
    def blue():
        return 2

    assert registry.choices() == ("red", "blue") and registry["blue"]() == 2
    assert "red: warm; blue: cold" == registry.describe()
    with pytest.raises(ValueError, match="colour 'green' is not one of 'red', 'blue'"):
        registry["green"]
    with pytest.raises(ValueError, match="already registered"):
        registry.register("red", value=3)


@pytest.fixture
def dummy_transfer():
    @TRANSFERS.register("first_vertex", "every landmark at the image of query vertex 0")
    def first_vertex(template, mapped_mm, options):
        return np.repeat(mapped_mm[..., :1, :], len(template.landmarks_mm), axis=-2)

    yield "first_vertex"
    TRANSFERS.unregister("first_vertex")


def test_a_registered_transfer_is_known_everywhere(dummy_transfer):
    config = LandmarkConfig(transfer=dummy_transfer)  # config validation reads the registry
    assert config.transfer == dummy_transfer
    args = build_parser().parse_args(
        [
            "landmark",
            "W",
            "--descriptors",
            "wks",
            "--templates",
            "T",
            "--out",
            "O",
            "--transfer",
            dummy_transfer,
        ]
    )  # CLI choices read it
    assert args.transfer == dummy_transfer
    assert (
        dummy_transfer
        in build_parser()._subparsers._group_actions[0].choices["landmark"].format_help()
    )


def test_a_registered_transfer_runs_in_the_estimator(dummy_transfer):
    from morphvq.config import ShapeSettings
    from morphvq.geometry.precompute import compute_operators
    from morphvq.geometry.synthetic import make_specimens
    from morphvq.matching.estimator import LandmarkTransfer
    from morphvq.matching.specimen import Specimen

    items = make_specimens(3, n_vertices=800, random_state=1)
    settings = ShapeSettings(n_basis=40, n_complex_basis=4)
    records = [
        Specimen(
            s.name,
            compute_operators(s.vertices, s.faces, settings),
            s.vertices,
            s.faces,
            landmarks=s.landmarks,
        )
        for s in items
    ]
    estimator = LandmarkTransfer(
        n_basis=20,
        zoomout_to=30,
        transfer=dummy_transfer,
        surface="free",
        extrinsic="off",
        symmetry="off",
    ).fit(records[1:])
    prediction = estimator.predict(records[0])
    used = np.isfinite(prediction.estimates[:, 0, 0])
    # every landmark of every template estimate is the same point: the dummy method ran
    assert np.allclose(prediction.estimates[used], prediction.estimates[used][:, :1])


def test_unknown_names_list_the_registered_choices():
    with pytest.raises(ConfigError, match="'vertex', 'barycentric', 'local_rigid', 'local_icp'"):
        LandmarkConfig(transfer="nearest")
    with pytest.raises(ValueError, match="combine method 'mean' is not one of 'median'"):
        combine_estimates(np.zeros((2, 1, 3)), "mean")
    assert set(COMBINERS) == {"median", "geometric_median", "trimmed_mean", "weighted_median"}


def test_a_registered_mesh_format_is_read_written_and_found(tmp_path):
    def read_xyz(path):
        data = np.loadtxt(path)
        n = int(data[0, 0])
        return data[1 : n + 1], data[n + 1 :].astype(np.int64)

    def write_xyz(path, vertices, faces):
        rows = np.vstack([[len(vertices), 0, 0], vertices, faces])
        np.savetxt(path, rows)

    MESH_FORMATS.register(".xyzf", "test format", MeshFormat(read_xyz, write_xyz))
    try:
        vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
        write_mesh(tmp_path / "tet.xyzf", vertices, faces)
        mesh = read_mesh(tmp_path / "tet.xyzf")
        assert np.array_equal(mesh.faces, faces) and np.allclose(mesh.vertices, vertices)
        assert list(find_meshes(tmp_path)) == ["tet"]
    finally:
        MESH_FORMATS.unregister(".xyzf")
