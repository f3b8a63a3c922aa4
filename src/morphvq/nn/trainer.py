"""Unsupervised training: the network runs once per shape per step, pairs are cheap.

Each step draws ``m = batch_shapes`` distinct shapes, computes their descriptors once and uses
all ``m (m - 1)`` ordered pairs. The learning rate decays linearly per step from ``lr_start``
to ``lr_end`` (``torch.optim.lr_scheduler.LambdaLR``); the soft-map sharpness ``alpha`` rises
linearly per epoch from ``alpha_start`` to ``alpha_end``. With ``validation_shapes`` > 0 those
shapes are held out and scored with the unsupervised loss over all their pairs after every
epoch; the model weights of the best epoch are what the model file serves. After every epoch
the full state (model, best model, optimizer, scheduler, epoch, step, numpy/torch/python RNG
states, configs) is written atomically to ``out_path``; ``resume=True`` continues from it
exactly as if the run had not been interrupted. The same file is the saved model
(:func:`morphvq.nn.features.load_model`).

Why one module of about 510 lines: one training loop with its exact-resume checkpointing and metric log, which must change together.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config import ShapeSettings, TrainConfig, config_from_dict, config_to_dict
from ..errors import CheckpointError, ConfigError, TrainingError
from ..geometry.operators import ShapeOperators
from .checkpoint import load_checkpoint, save_checkpoint
from .convert import ShapeTensors, input_features, resolve_device, to_tensors
from .diffusion_net import DiffusionNet
from .fmap_layers import pairwise_maps
from .losses import TERM_NAMES, unsupervised_loss

__all__ = ["TrainProgress", "TrainResult", "Trainer", "train_model", "random_rotation"]

logger = logging.getLogger(__name__)

CHECKPOINT_KIND = "diffusion-net-fmap"
# Settings that may differ on resume without changing the optimisation.
_RESUME_FREE = ("device", "threads")


@dataclass(frozen=True)
class TrainProgress:
    """What a progress callback receives after every step."""

    epoch: int  # 0-based epoch of the step
    epochs: int
    step: int  # steps done, 1-based
    total_steps: int
    loss: float
    terms: dict[str, float]
    lr: float
    alpha: float
    elapsed_s: float
    eta_s: float


@dataclass(frozen=True)
class TrainResult:
    """Where the model went and how training ended."""

    model_path: Path
    epochs: int
    steps: int
    final_loss: float
    seconds: float
    device: str
    log_path: Path | None
    best_validation_loss: float | None = None  # with validation_shapes > 0
    best_epoch: int | None = None  # 1-based epoch whose weights the model file serves


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (3, 3) float64 (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))[None, :]
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def dataset_fingerprint(operators_list: Sequence[ShapeOperators]) -> str:
    """SHA-256 over every shape's normalised vertices and faces (order matters)."""
    digest = hashlib.sha256()
    for operators in operators_list:
        digest.update(np.ascontiguousarray(operators.vertices_normalized).tobytes())
        digest.update(np.ascontiguousarray(operators.faces).tobytes())
    return digest.hexdigest()


class Trainer:
    """Train a :class:`DiffusionNet` on a collection of shapes without supervision.

    Parameters
    ----------
    config : TrainConfig
    shape_settings : ShapeSettings
        How the operators were computed (saved with the model, used for WKS inputs).
    """

    def __init__(self, config: TrainConfig, shape_settings: ShapeSettings = ShapeSettings()):
        self.config = config
        self.shape_settings = shape_settings

    # ----------------------------------------------------------------- data
    def _prepare(self, operators_list: Sequence[ShapeOperators], device: torch.device):
        config, network = self.config, self.config.network
        if len(operators_list) < config.batch_shapes:
            raise ConfigError(
                f"{len(operators_list)} shapes but TrainConfig.batch_shapes="
                f"{config.batch_shapes}; lower batch_shapes or add shapes"
            )
        n_basis = max(network.n_diffusion_basis, config.n_fmap_basis)
        shapes = []
        for index, operators in enumerate(operators_list):
            if operators.evals.shape[0] < n_basis:
                raise ConfigError(
                    f"shape {index} has {operators.evals.shape[0]} eigenpairs but the network "
                    f"and maps need {n_basis}; lower NetworkConfig.n_diffusion_basis / "
                    "TrainConfig.n_fmap_basis or recompute with larger ShapeSettings.n_basis"
                )
            features = input_features(operators, network, self.shape_settings)
            shapes.append(
                to_tensors(operators, features, device, n_basis, config.n_complex_fmap_basis)
            )
        return shapes

    # --------------------------------------------------------------- driver
    def train(
        self,
        operators_list: Sequence[ShapeOperators],
        out_path: str | os.PathLike,
        resume: bool = False,
        progress: Callable[[TrainProgress], None] | None = None,
        log_path: str | os.PathLike | None = None,
        tensorboard_dir: str | os.PathLike | None = None,
    ) -> TrainResult:
        """Run (or resume) training and return where the model is.

        Raises
        ------
        ConfigError
            Too few shapes or eigenpairs, or a resumed checkpoint with another config.
        CheckpointError
            If ``resume`` finds a corrupt, tampered or foreign checkpoint.
        """
        config = self.config
        started = time.perf_counter()
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        device = resolve_device(config.device)
        out_path = Path(out_path)
        shapes = self._prepare(operators_list, device)
        validation: list = []
        if config.validation_shapes:
            if len(shapes) - config.validation_shapes < config.batch_shapes:
                raise ConfigError(
                    f"{len(shapes)} shapes leave fewer than batch_shapes={config.batch_shapes} "
                    f"for training after validation_shapes={config.validation_shapes}"
                )
            # Every k-th shape is held out: deterministic, and spread over the collection.
            held = set(
                np.linspace(0, len(shapes) - 1, config.validation_shapes).round().astype(int)
            )
            validation = [shape for i, shape in enumerate(shapes) if i in held]
            shapes = [shape for i, shape in enumerate(shapes) if i not in held]
        n_shapes, m = len(shapes), config.batch_shapes
        steps_per_epoch = config.steps_per_epoch or math.ceil(
            n_shapes * (n_shapes - 1) / (m * (m - 1))
        )
        if config.max_steps_per_epoch and not config.steps_per_epoch:
            # Shapes are sampled per step, so a cap bounds the cost whatever the number of
            # shapes (every pair once per epoch is 8 million steps at 10,000 shapes).
            steps_per_epoch = min(steps_per_epoch, config.max_steps_per_epoch)
        total_steps = steps_per_epoch * config.epochs
        fingerprint = dataset_fingerprint(operators_list)

        torch.manual_seed(config.random_state)
        model = DiffusionNet(config.network, shapes[0].features.shape[1]).to(device)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr_start)
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer,
            lambda index: (
                _linear(config.lr_start, config.lr_end, index, total_steps) / config.lr_start
            ),
        )
        rng = np.random.default_rng(config.random_state)
        random.seed(config.random_state)
        epoch, step, final_loss = 0, 0, float("nan")
        best: dict[str, Any] = {"loss": math.inf, "epoch": None, "model": None}
        if resume and out_path.exists():
            state = load_checkpoint(out_path, map_location=device)
            self._check_resumable(state, out_path, fingerprint)
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            epoch, step = int(state["epoch"]), int(state["step"])
            if "last_epoch" in state["scheduler"]:
                scheduler.load_state_dict(state["scheduler"])
            else:  # a checkpoint from before the scheduler: its step is the schedule
                scheduler.last_epoch = step
                for group in optimizer.param_groups:
                    group["lr"] = _linear(config.lr_start, config.lr_end, step, total_steps)
            final_loss = float(state["final_loss"])
            best = state.get("best") or best
            _set_rng_states(state["rng"], rng, device)
            logger.info("resumed %s at epoch %d, step %d", out_path, epoch, step)
        elif resume:
            logger.warning("%s does not exist: starting a new run", out_path)

        log = _MetricLog(log_path, tensorboard_dir, keep_until_step=step if resume else None)
        mirrored_cache: dict[int, ShapeTensors] = {}
        steps_this_run, run_started = 0, time.perf_counter()
        try:
            while epoch < config.epochs:
                alpha = _linear(config.alpha_start, config.alpha_end, epoch, config.epochs)
                model.train()
                for _ in range(steps_per_epoch):
                    lr = optimizer.param_groups[0]["lr"]
                    terms = self._step(model, optimizer, shapes, mirrored_cache, rng, alpha)
                    scheduler.step()
                    step += 1
                    steps_this_run += 1
                    final_loss = terms["total"]
                    elapsed = time.perf_counter() - run_started
                    eta = elapsed / steps_this_run * (total_steps - step)
                    record = {"epoch": epoch, "step": step, "lr": lr, "alpha": alpha, **terms}
                    log.write(record)
                    if progress is not None:
                        progress(
                            TrainProgress(
                                epoch,
                                config.epochs,
                                step,
                                total_steps,
                                terms["total"],
                                terms,
                                lr,
                                alpha,
                                elapsed,
                                eta,
                            )
                        )
                epoch += 1
                if validation:
                    score = self._validate(model, validation, alpha)
                    log.write({"epoch": epoch - 1, "step": step, "validation": score})
                    logger.info("epoch %d/%d: validation loss %.4g", epoch, config.epochs, score)
                    if score < best["loss"]:
                        best = {
                            "loss": score,
                            "epoch": epoch,
                            "model": {
                                k: v.detach().cpu().clone() for k, v in model.state_dict().items()
                            },
                        }
                self._save(
                    out_path,
                    model,
                    optimizer,
                    scheduler,
                    epoch,
                    step,
                    rng,
                    device,
                    final_loss,
                    fingerprint,
                    n_shapes,
                    best,
                )
                logger.info("epoch %d/%d: loss %.4g", epoch, config.epochs, final_loss)
        finally:
            log.close()
        return TrainResult(
            out_path,
            epoch,
            step,
            final_loss,
            time.perf_counter() - started,
            str(device),
            None if log_path is None else Path(log_path),
            best["loss"] if best["epoch"] is not None else None,
            best["epoch"],
        )

    def _maps(self, features, shapes, rng, alpha):
        """Maps of every ordered pair, with the losses' needs (one place for steps and validation)."""
        config, weights = self.config, self.config.losses
        return pairwise_maps(
            features,
            shapes,
            n_basis=config.n_fmap_basis,
            n_complex_basis=config.n_complex_fmap_basis,
            lam=config.fmap_lambda,
            gamma=config.resolvent_gamma,
            alpha=alpha,
            n_samples=config.n_soft_samples,
            rng=rng,
            with_soft_maps=weights.coupling != 0 or weights.orthogonality_maps == "all",
            with_complex=weights.complex_orthogonality != 0,
        )

    @torch.no_grad()
    def _validate(self, model, shapes, alpha) -> float:
        """Mean unsupervised loss over every ordered pair of the held-out shapes."""
        config = self.config
        model.eval()
        rng = np.random.default_rng(config.random_state + 1)  # the same samples every epoch
        maps = self._maps([model(shape) for shape in shapes], shapes, rng, alpha)
        model.train()
        return float(unsupervised_loss(maps, config.losses)["total"])

    # ----------------------------------------------------------------- step
    def _step(self, model, optimizer, shapes, mirrored_cache, rng, alpha) -> dict[str, float]:
        config = self.config
        batch = rng.choice(len(shapes), size=config.batch_shapes, replace=False)
        batch_shapes = []
        for index in batch:
            shape = shapes[int(index)]
            if config.mirror_probability > 0 and rng.random() < config.mirror_probability:
                if int(index) not in mirrored_cache:
                    mirrored_cache[int(index)] = shape.mirror()
                shape = mirrored_cache[int(index)]
            if config.network.in_features == "xyz":
                rotation = torch.as_tensor(
                    random_rotation(rng), dtype=shape.features.dtype, device=shape.features.device
                )
                shape = shape.with_features(shape.features @ rotation.T)
            batch_shapes.append(shape)
        optimizer.zero_grad(set_to_none=True)
        features = [model(shape) for shape in batch_shapes]
        weights = config.losses
        maps = self._maps(features, batch_shapes, rng, alpha)
        terms = unsupervised_loss(maps, weights)
        if not torch.isfinite(terms["total"]):
            bad = [name for name, value in terms.items() if not torch.isfinite(value)]
            raise TrainingError(
                f"training stopped: the loss became non-finite ({', '.join(bad)}); the last "
                "epoch checkpoint is intact. Lower lr_start, or check the meshes in "
                "prepare_report.csv for defects"
            )
        terms["total"].backward()
        if config.gradient_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.gradient_clip)
        optimizer.step()
        return {name: float(value.detach()) for name, value in terms.items()}

    # ----------------------------------------------------------- checkpoint
    def _save(
        self,
        out_path,
        model,
        optimizer,
        scheduler,
        epoch,
        step,
        rng,
        device,
        final_loss,
        fingerprint,
        n_shapes,
        best,
    ) -> None:
        payload: dict[str, Any] = {
            "kind": CHECKPOINT_KIND,
            "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "best": best if best["epoch"] is not None else None,
            "optimizer": _to_cpu(optimizer.state_dict()),
            "scheduler": scheduler.state_dict(),
            "epoch": epoch,
            "step": step,
            "complete": epoch >= self.config.epochs,
            "final_loss": final_loss,
            "rng": _get_rng_states(rng, device),
            "in_channels": int(model.in_channels),
            "train_config": config_to_dict(self.config),
            "network_config": config_to_dict(self.config.network),
            "shape_settings": config_to_dict(self.shape_settings),
            "dataset_fingerprint": fingerprint,
            "n_shapes": n_shapes,
            "torch_version": str(torch.__version__),
        }
        save_checkpoint(out_path, payload)

    def _check_resumable(self, state: dict, path: Path, fingerprint: str) -> None:
        if state.get("kind") != CHECKPOINT_KIND:
            raise CheckpointError(f"{path}: not a morphvq training checkpoint")
        saved = config_from_dict(TrainConfig, state["train_config"], f"{path}:train_config")
        ours, theirs = config_to_dict(self.config), config_to_dict(saved)
        for key in _RESUME_FREE:
            ours.pop(key), theirs.pop(key)
        if ours != theirs:
            changed = sorted(k for k in ours if ours[k] != theirs.get(k))
            raise ConfigError(
                f"{path}: cannot resume with a different TrainConfig (changed: {changed}); "
                "use the saved config or start a new run without --resume"
            )
        if state["shape_settings"] != config_to_dict(self.shape_settings):
            raise ConfigError(f"{path}: cannot resume with different ShapeSettings")
        if state["dataset_fingerprint"] != fingerprint:
            raise ConfigError(f"{path}: cannot resume on different shapes (or another order)")


def train_model(
    operators_list: Sequence[ShapeOperators],
    config: TrainConfig,
    shape_settings: ShapeSettings,
    out_path: str | os.PathLike,
    resume: bool = False,
    progress: Callable[[TrainProgress], None] | None = None,
    log_path: str | os.PathLike | None = None,
    tensorboard_dir: str | os.PathLike | None = None,
) -> TrainResult:
    """One-call training: ``Trainer(config, shape_settings).train(...)``."""
    return Trainer(config, shape_settings).train(
        operators_list, out_path, resume, progress, log_path, tensorboard_dir
    )


def _linear(start: float, end: float, index: int, count: int) -> float:
    """``start`` at ``index=0``, ``end`` at ``index=count-1``, linear in between."""
    if count <= 1:
        return float(end)
    return float(start + (end - start) * min(index, count - 1) / (count - 1))


def _to_cpu(value):
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: _to_cpu(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_cpu(v) for v in value]
    return value


def _get_rng_states(rng: np.random.Generator, device: torch.device) -> dict[str, Any]:
    version, internal, gauss = random.getstate()
    states: dict[str, Any] = {
        "numpy": rng.bit_generator.state,
        "torch": torch.get_rng_state(),
        "python": [version, list(internal), gauss],
    }
    if device.type == "cuda":
        states["cuda"] = torch.cuda.get_rng_state(device)
    return states


def _set_rng_states(states: dict[str, Any], rng: np.random.Generator, device) -> None:
    rng.bit_generator.state = states["numpy"]
    torch.set_rng_state(states["torch"].cpu())
    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))
    if device.type == "cuda" and "cuda" in states:
        torch.cuda.set_rng_state(states["cuda"].cpu(), device)


class _MetricLog:
    """Per-step JSONL (and optionally TensorBoard) metrics; resumes drop steps past a save."""

    def __init__(self, path, tensorboard_dir, keep_until_step: int | None) -> None:
        self.handle = None
        self.writer = None
        if path is not None:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            if keep_until_step is not None and path.exists():
                kept = [
                    line
                    for line in path.read_text().splitlines()
                    if line.strip() and json.loads(line)["step"] <= keep_until_step
                ]
                path.write_text("".join(line + "\n" for line in kept))
            else:
                path.write_text("")
            self.handle = open(path, "a", encoding="utf-8")  # noqa: SIM115
        if tensorboard_dir is not None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                logger.warning("tensorboard is not installed (pip install tensorboard): skipped")
            else:
                self.writer = SummaryWriter(str(tensorboard_dir))

    def write(self, record: dict[str, Any]) -> None:
        if self.handle is not None:
            self.handle.write(json.dumps(record) + "\n")
            self.handle.flush()
        if self.writer is not None:
            for name in (*TERM_NAMES, "total", "lr", "alpha"):
                self.writer.add_scalar(f"train/{name}", record[name], record["step"])

    def close(self) -> None:
        if self.handle is not None:
            self.handle.close()
        if self.writer is not None:
            self.writer.close()
