"""Trainer: loss goes down, exact resume, metrics log, checkpoints refused when tampered."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from morphvq.config import NetworkConfig, TrainConfig
from morphvq.errors import CheckpointError, ConfigError
from morphvq.nn import (
    FeatureExtractor,
    compute_features,
    load_checkpoint,
    load_model,
    save_checkpoint,
    train_model,
)


def _config(network, **kwargs):
    defaults = dict(
        epochs=2,
        batch_shapes=3,
        steps_per_epoch=3,
        n_fmap_basis=15,
        n_complex_fmap_basis=10,
        n_soft_samples=200,
        random_state=0,
        network=network,
    )
    defaults.update(kwargs)
    return TrainConfig(**defaults)


class _Interrupt(Exception):
    pass


def test_a_few_hundred_steps_lower_the_loss(train_operators, shape_settings, tmp_path):
    network = NetworkConfig(width=16, n_blocks=2, out_channels=16, n_diffusion_basis=40)
    config = _config(network, epochs=4, steps_per_epoch=50, lr_start=2e-3, lr_end=2e-4)
    totals = []
    result = train_model(
        train_operators,
        config,
        shape_settings,
        tmp_path / "model.ckpt",
        progress=lambda p: totals.append(p.loss),
        log_path=tmp_path / "log.jsonl",
    )
    assert result.steps == 200 and result.epochs == 4 and result.device == "cpu"
    assert np.mean(totals[-20:]) < 0.5 * np.mean(totals[:20])
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 201))
    assert rows[0]["lr"] == pytest.approx(2e-3) and rows[-1]["lr"] == pytest.approx(2e-4)
    assert rows[0]["alpha"] == pytest.approx(1.0) and rows[-1]["alpha"] == pytest.approx(100.0)
    parts = ("orthogonality", "coupling", "complex_orthogonality", "bijectivity")
    for row in rows[:5]:
        assert row["total"] == pytest.approx(sum(row[k] for k in parts), rel=1e-6)


def test_resume_after_an_interrupted_epoch_continues_with_the_same_state(
    train_operators, shape_settings, tmp_path
):
    network = NetworkConfig(
        in_features="xyz", width=8, n_blocks=1, out_channels=8, dropout=0.2, n_diffusion_basis=40
    )
    config = _config(network)
    straight = train_model(train_operators, config, shape_settings, tmp_path / "a.ckpt")

    def interrupt(progress):
        if progress.step == 5:  # inside the second epoch
            raise _Interrupt

    with pytest.raises(_Interrupt):
        train_model(
            train_operators,
            config,
            shape_settings,
            tmp_path / "b.ckpt",
            progress=interrupt,
            log_path=tmp_path / "b.jsonl",
        )
    half = load_checkpoint(tmp_path / "b.ckpt")
    assert half["epoch"] == 1 and half["step"] == 3 and not half["complete"]
    resumed = train_model(
        train_operators,
        config,
        shape_settings,
        tmp_path / "b.ckpt",
        resume=True,
        log_path=tmp_path / "b.jsonl",
    )
    assert resumed.steps == straight.steps == 6
    assert resumed.final_loss == straight.final_loss
    a, b = load_checkpoint(tmp_path / "a.ckpt"), load_checkpoint(tmp_path / "b.ckpt")
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name
    assert torch.equal(a["rng"]["torch"], b["rng"]["torch"])
    assert a["rng"]["numpy"] == b["rng"]["numpy"]
    steps = [json.loads(line)["step"] for line in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]
    with pytest.raises(ConfigError, match="different TrainConfig"):
        train_model(
            train_operators,
            _config(network, lr_start=1e-3),
            shape_settings,
            tmp_path / "b.ckpt",
            resume=True,
        )
    with pytest.raises(ConfigError, match="different shapes"):
        train_model(train_operators[::-1], config, shape_settings, tmp_path / "b.ckpt", resume=True)


@pytest.fixture(scope="module")
def trained(train_operators, shape_settings, tmp_path_factory):
    network = NetworkConfig(width=8, n_blocks=1, out_channels=6, n_diffusion_basis=40)
    path = tmp_path_factory.mktemp("model") / "model.ckpt"
    train_model(train_operators, _config(network, epochs=1), shape_settings, path)
    return path


def test_saved_model_loads_with_its_config_and_computes_features(
    trained, train_operators, shape_settings
):
    model, metadata = load_model(trained, device="cpu")
    assert metadata.shape_settings == shape_settings
    assert metadata.network.out_channels == 6 and metadata.complete
    features = compute_features(model, train_operators[0], shape_settings=shape_settings)
    assert features.shape == (train_operators[0].n_vertices, 6)
    assert features.dtype == np.float32
    extractor = FeatureExtractor(trained, device="cpu")
    many = extractor.transform_many(train_operators[:2])
    np.testing.assert_allclose(many[0], features, rtol=1e-5, atol=1e-6)
    raw = torch.load(trained, weights_only=True)  # plain types only
    assert raw["format"] == "morphvq-checkpoint"


def test_tampered_checkpoint_is_refused(trained, tmp_path):
    data = bytearray(trained.read_bytes())
    record = torch.load(trained, weights_only=True)
    payload = record["payload"].numpy().tobytes()
    offset = bytes(data).find(payload[200:260])
    assert offset > 0
    data[offset + 10] ^= 0xFF
    tampered = tmp_path / "tampered.ckpt"
    tampered.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="digest mismatch"):
        load_model(tampered)


def test_edited_payload_with_old_digest_is_refused(trained, tmp_path):
    record = torch.load(trained, weights_only=True)
    state = load_checkpoint(trained)
    state["model"]["last.bias"] += 1.0
    save_checkpoint(tmp_path / "edited.ckpt", state)  # a valid file with a new digest...
    edited = torch.load(tmp_path / "edited.ckpt", weights_only=True)
    edited["sha256"] = record["sha256"]  # ...given the original digest
    torch.save(edited, tmp_path / "edited.ckpt")
    with pytest.raises(CheckpointError, match="digest mismatch"):
        load_checkpoint(tmp_path / "edited.ckpt")


def test_foreign_files_are_refused(tmp_path):
    foreign = tmp_path / "authors.pth"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, foreign)
    with pytest.raises(CheckpointError, match="not a morphvq checkpoint"):
        load_model(foreign)
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable morphvq checkpoint"):
        load_model(garbage)
    with pytest.raises(CheckpointError, match="not found"):
        load_model(tmp_path / "missing.ckpt")
    other_kind = tmp_path / "other.ckpt"
    save_checkpoint(other_kind, {"kind": "something-else"})
    with pytest.raises(CheckpointError, match="not a morphvq model"):
        load_model(other_kind)


def test_unsafe_payload_is_not_written(tmp_path):
    with pytest.raises(CheckpointError, match="non-plain"):
        save_checkpoint(tmp_path / "x.ckpt", {"config": TrainConfig()})
    assert not (tmp_path / "x.ckpt").exists()


def test_too_few_shapes_or_eigenpairs_are_config_errors(train_operators, shape_settings, tmp_path):
    network = NetworkConfig(width=8, n_blocks=1, out_channels=6, n_diffusion_basis=40)
    with pytest.raises(ConfigError, match="batch_shapes"):
        train_model(train_operators[:2], _config(network), shape_settings, tmp_path / "m.ckpt")
    with pytest.raises(ConfigError, match="n_diffusion_basis"):
        train_model(
            train_operators,
            _config(NetworkConfig(n_diffusion_basis=128)),
            shape_settings,
            tmp_path / "m.ckpt",
        )


def test_validation_keeps_the_best_epoch_and_the_scheduler_is_saved(shape_settings, tmp_path):
    from tests.nn.conftest import _operators

    operators = [_operators(index, 500) for index in range(6)]
    network = NetworkConfig(width=8, n_blocks=1, out_channels=8, n_diffusion_basis=40)
    config = _config(network, epochs=3, validation_shapes=2, lr_start=2e-3)
    result = train_model(
        operators, config, shape_settings, tmp_path / "m.ckpt", log_path=tmp_path / "log.jsonl"
    )
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    scores = [r["validation"] for r in rows if "validation" in r]
    assert len(scores) == 3 and all(np.isfinite(scores))
    assert result.best_validation_loss == pytest.approx(min(scores))
    assert result.best_epoch == 1 + int(np.argmin(scores))
    state = load_checkpoint(tmp_path / "m.ckpt")
    assert state["scheduler"]["last_epoch"] == result.steps  # torch's LambdaLR state
    assert state["best"]["epoch"] == result.best_epoch
    model, _ = load_model(tmp_path / "m.ckpt")
    for name, tensor in model.state_dict().items():  # the file serves the best weights
        assert torch.equal(tensor, state["best"]["model"][name]), name
    with pytest.raises(ConfigError, match="validation_shapes"):
        TrainConfig(validation_shapes=1)
    with pytest.raises(ConfigError, match="fewer than batch_shapes"):
        train_model(
            operators[:4], _config(network, validation_shapes=2), shape_settings, tmp_path / "x"
        )


def test_training_is_the_same_in_metres_and_millimetres(shape_settings, tmp_path):
    """Operators are computed on the unit-area shape: the unit must not change training."""
    from morphvq.geometry.precompute import compute_operators
    from morphvq.geometry.synthetic import make_specimen

    network = NetworkConfig(width=8, n_blocks=1, out_channels=8, n_diffusion_basis=40)
    config = _config(network, epochs=1, steps_per_epoch=4)
    losses = {}
    for unit, scale in (("mm", 1.0), ("m", 1e-3)):
        operators = []
        for index in range(4):
            specimen = make_specimen(index, n_vertices=500, random_state=0)
            operators.append(
                compute_operators(specimen.vertices * scale, specimen.faces, shape_settings)
            )
        steps = []
        train_model(
            operators,
            config,
            shape_settings,
            tmp_path / f"{unit}.ckpt",
            progress=lambda p, steps=steps: steps.append(p.loss),
        )
        losses[unit] = steps
    assert all(np.isfinite(losses["m"]))
    np.testing.assert_allclose(losses["m"], losses["mm"], rtol=1e-3)
