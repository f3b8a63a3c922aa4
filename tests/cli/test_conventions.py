"""CLI conventions and early, named errors for bad settings (exit codes, -q anywhere, config)."""

from __future__ import annotations

import os
import stat

import pytest
import yaml

from morphvq.atomic import write_text_atomic
from morphvq.cli.main import main
from morphvq.config import (
    LandmarkConfig,
    RunConfig,
    ShapeSettings,
    TrainConfig,
    config_from_dict,
    load_yaml_config,
)
from morphvq.errors import ConfigError


@pytest.mark.parametrize(
    "cls, data, words",
    [
        (TrainConfig, {"epochs": 2.5}, "epochs must be an integer, got 2.5"),
        (TrainConfig, {"epochs": "3"}, "epochs must be an integer, got '3'"),
        (TrainConfig, {"network": {"width": "wide"}}, "network: width must be an integer"),
        (TrainConfig, {"network": 5}, "network must be a mapping"),
        (TrainConfig, {"n_fmap_basis": 0}, "n_fmap_basis must be >= 1"),
        (TrainConfig, {"mirror_probability": "high"}, "mirror_probability must be a number"),
        (ShapeSettings, {"n_basis": 12.5}, "n_basis must be an integer, got 12.5"),
        (ShapeSettings, {"n_basis": "abc"}, "n_basis must be an integer, got 'abc'"),
        (LandmarkConfig, {"n_fmap_basis": 0}, "n_fmap_basis must be >= 1"),
        (LandmarkConfig, {"local_radius": 1.5}, "fraction of the specimen size"),
        (LandmarkConfig, {"transfer": 3}, "transfer must be a string"),
        (LandmarkConfig, {"n_templates": -3}, "must be >= 0"),
        (LandmarkConfig, {"symmetry": "on"}, "symmetry='on' is not one of"),
        (LandmarkConfig, {"extrinsic_widths": [0.2, 5.0]}, "extrinsic_widths"),
        (LandmarkConfig, {"extrinsic_widths": []}, "non-empty list"),
        (LandmarkConfig, {"extrinsic_samples": 1}, "extrinsic_samples must be >= 3"),
        (LandmarkConfig, {"extrinsic_steps": 0}, "extrinsic_steps must be >= 1"),
        (LandmarkConfig, {"extrinsic_coverage": -1.0}, "extrinsic_coverage=-1.0 must be in"),
        (LandmarkConfig, {"rank_by_fit": "yes"}, "rank_by_fit must be true or false"),
        (LandmarkConfig, {"fine_icp_iterations": -1}, "fine_icp_iterations must be >= 0"),
        (LandmarkConfig, {"fine_patch_radius": 2.0}, "fine_patch_radius=2.0: a fraction"),
        (RunConfig, {"landmark": {"n_templates": -1}}, "landmark: LandmarkConfig.n_templates"),
        (RunConfig, {"training": {}}, "unknown key(s) ['training']"),
    ],
)
def test_wrong_config_values_are_rejected_by_name(cls, data, words):
    with pytest.raises(ConfigError) as caught:
        config_from_dict(cls, data, "my.yaml")
    assert words in str(caught.value) and "\n" not in str(caught.value)


def test_ints_are_accepted_for_floats_and_stay_typed():
    config = config_from_dict(TrainConfig, {"lr_start": 1, "epochs": 4})
    assert config.lr_start == 1.0 and isinstance(config.lr_start, float)
    assert config.epochs == 4 and isinstance(config.epochs, int)


@pytest.mark.parametrize(
    "name, text, words",
    [
        ("bad.yaml", "epochs: [1, 2\nlr_start: 1\n", "not valid YAML (line"),
        ("bad.json", '{"epochs": 3,,}', "not valid JSON (line 1"),
    ],
)
def test_config_files_with_syntax_errors_name_the_place(tmp_path, name, text, words):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_yaml_config(TrainConfig, path)
    assert str(path) in str(caught.value) and words in str(caught.value)


def test_cli_config_error_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "train.yaml"
    path.write_text("epochs: 2.5\n")
    work = tmp_path / "work"
    work.mkdir()
    code = main(["train", str(work), "--model", str(tmp_path / "m.pt"), "--config", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "epochs must be an integer" in err[0]


def test_negative_template_count_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as caught:
        main(
            [
                "landmark",
                "w",
                "--descriptors",
                "wks",
                "--templates",
                "t",
                "--out",
                "o",
                "--n-templates",
                "-3",
            ]
        )
    assert caught.value.code == 2
    assert "must be 0 or more" in capsys.readouterr().err


@pytest.mark.parametrize(
    "verb, cls",
    [
        ("prepare", ShapeSettings),
        ("train", TrainConfig),
        ("landmark", LandmarkConfig),
        ("correspond", LandmarkConfig),
        ("semilandmarks", LandmarkConfig),
        ("run", RunConfig),
    ],
)
def test_config_verb_prints_loadable_defaults(verb, cls, tmp_path, capsys):
    assert main(["config", verb]) == 0
    path = tmp_path / "defaults.yaml"
    path.write_text(capsys.readouterr().out)
    assert load_yaml_config(cls, path) == cls()
    assert yaml.safe_load(path.read_text())


def test_quiet_and_verbose_work_after_the_verb(capsys):
    assert main(["config", "train", "-q"]) == 0
    assert main(["-v", "config", "landmark", "-v"]) == 0


def test_help_documents_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["prepare", "--help"])
    out = capsys.readouterr().out
    assert "exit codes: 0" in out and "130 interrupted" in out


def test_atomic_writes_respect_the_umask(tmp_path):
    previous = os.umask(0o022)
    try:
        import importlib

        import morphvq.atomic as atomic

        importlib.reload(atomic)
        path = atomic.write_text_atomic(tmp_path / "shared.csv", "a,b\n")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
    finally:
        os.umask(previous)
        importlib.reload(atomic)
    assert write_text_atomic(tmp_path / "x.txt", "x").read_text() == "x"


def test_outputs_that_cannot_be_written_fail_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    work = tmp_path / "work"
    work.mkdir()
    code = main(["prepare", str(tmp_path), "--work", str(blocker / "work")])
    err = capsys.readouterr().err
    assert code == 2 and "is a file" in err and str(blocker) in err
    code = main(["train", str(work), "--model", str(tmp_path)])
    assert code == 2 and "is a folder" in capsys.readouterr().err


def test_model_that_is_a_folder_or_not_a_model_is_named(tmp_path):
    from morphvq.errors import CheckpointError
    from morphvq.nn.checkpoint import load_checkpoint

    with pytest.raises(CheckpointError, match="is a folder"):
        load_checkpoint(tmp_path)
    junk = tmp_path / "model.pt"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint(junk)
    assert "weights_only" not in str(caught.value) and str(junk) in str(caught.value)


def test_json_summary_on_stdout_and_messages_on_stderr(tmp_path, capsys):
    import json

    from morphvq.geometry.synthetic import write_synthetic_dataset

    data = write_synthetic_dataset(tmp_path / "data", 3, n_vertices=600, random_state=2)
    code = main(
        [
            "prepare",
            str(data.mesh_dir),
            "--work",
            str(tmp_path / "w"),
            "--jobs",
            "1",
            "--json",
            "-q",
        ]
    )
    captured = capsys.readouterr()
    summary = json.loads(captured.out)  # stdout is one JSON object, nothing else
    assert code == 0 and summary["exit_code"] == 0 and summary["command"] == "prepare"
    assert sorted(summary["prepared"]) == sorted(data.names) and summary["failed"] == {}
    assert "prepared 3 specimens" in captured.err
    code = main(
        [
            "--json",
            "landmark",
            str(tmp_path / "nothing"),
            "--descriptors",
            "wks",
            "--templates",
            str(data.landmark_dir),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    failed = json.loads(capsys.readouterr().out)
    assert (
        code == 2
        and failed["exit_code"] == 2
        and "not a prepared work directory" in failed["error"]
    )


def test_jobs_and_cluster_on_every_verb_that_runs_per_specimen_work(capsys):
    from morphvq.cli.main import build_parser

    parser = build_parser()
    verbs = parser._subparsers._group_actions[0].choices
    for verb in ("prepare", "landmark", "correspond", "semilandmarks", "run"):
        text = verbs[verb].format_help()
        assert "--jobs" in text and "--cluster" in text, verb
    with pytest.raises(SystemExit):
        main(["prepare", "x", "--work", "w", "--jobs", "zero"])
    assert main(["prepare", "x", "--work", "w", "--jobs", "0"]) == 2
    assert "-1 for all cores" in capsys.readouterr().err


def _verbs():
    from morphvq.cli.main import build_parser

    return build_parser()._subparsers._group_actions[0].choices


def test_every_argument_of_every_verb_has_help():
    missing = [
        f"{verb} {action.dest}"
        for verb, parser in _verbs().items()
        for action in parser._actions
        if action.dest != "help" and not (action.help or "").strip()
    ]
    assert not missing, missing


@pytest.mark.parametrize(
    "verb, options",
    [
        ("prepare", {"--config", "--id-pattern", "--jobs", "--cluster"}),
        ("train", {"--config", "--seed", "--device"}),
        ("landmark", {"--config", "--seed", "--device", "--id-pattern", "--jobs", "--cluster"}),
        ("correspond", {"--config", "--seed", "--device", "--jobs", "--cluster"}),
        ("semilandmarks", {"--config", "--seed", "--device", "--jobs", "--cluster"}),
        ("run", {"--config", "--seed", "--device", "--id-pattern", "--jobs", "--cluster"}),
    ],
)
def test_shared_options_on_every_verb_they_apply_to(verb, options):
    given = {flag for action in _verbs()[verb]._actions for flag in action.option_strings}
    assert options <= given, sorted(options - given)


def test_run_passes_config_sections_seed_device_and_id_pattern(tmp_path, monkeypatch, capsys):
    """``run`` applies its YAML sections and the shared options to every stage it runs."""
    import morphvq.workflow.run as run_module

    seen = {}

    def fake_run_pipeline(*args, **kwargs):
        seen.update(kwargs)
        raise ConfigError("stopped by the test")

    monkeypatch.setattr(run_module, "run_pipeline", fake_run_pipeline)
    config = tmp_path / "run.yaml"
    config.write_text(
        "prepare:\n  n_basis: 90\ntrain:\n  epochs: 2\n"
        "landmark:\n  n_templates: 3\n  extrinsic_widths: [0.3, 0.1]\n"
    )
    argv = ["run", "meshes", "--templates", "t", "--out", str(tmp_path / "o")]
    extra = ["--config", str(config), "--seed", "7", "--device", "cpu", "--id-pattern", "(.*)_x"]
    assert main([*argv, *extra]) == 2
    assert "stopped by the test" in capsys.readouterr().err
    assert seen["settings"].n_basis == 90
    assert seen["train_config"].epochs == 2 and seen["train_config"].random_state == 7
    landmark = seen["landmark_config"]
    assert landmark.n_templates == 3 and landmark.random_state == 7
    assert landmark.extrinsic_widths == (0.3, 0.1)
    assert seen["device"] == "cpu" and seen["id_pattern"] == "(.*)_x"
    # Without options the defaults go through unchanged.
    seen.clear()
    assert main(argv) == 2
    assert seen["settings"] == ShapeSettings() and seen["landmark_config"] == LandmarkConfig()
    assert seen["device"] is None and seen["id_pattern"] is None


def test_extrinsic_settings_are_config_keys_the_estimator_receives():
    from morphvq.matching.estimator import LandmarkTransfer

    config = config_from_dict(
        LandmarkConfig, {"extrinsic_samples": 40, "extrinsic_widths": [0.3], "rank_by_fit": False}
    )
    params = LandmarkTransfer.from_config(config).get_params()
    assert params["extrinsic_samples"] == 40
    assert params["extrinsic_widths"] == (0.3,)
    assert params["rank_by_fit"] is False
