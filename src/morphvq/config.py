"""Typed, frozen settings for every stage, loadable from YAML with unknown keys rejected.

Each dataclass is a plain value: it can be hashed into cache keys, saved beside every run and
checkpoint, and reloaded exactly. Defaults are the ones chosen by ``benchmarks/`` (see
``benchmarks/RESULTS.md`` for what was measured).
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from .errors import ConfigError

__all__ = [
    "DEFAULT_TARGET_VERTICES",
    "ShapeSettings",
    "NetworkConfig",
    "LossWeights",
    "TrainConfig",
    "LandmarkConfig",
    "RunConfig",
    "config_from_dict",
    "config_to_dict",
    "load_yaml_config",
]

T = TypeVar("T")

# Vertex budget of `prepare` (0 or None keeps the full resolution). Chosen on the skulls:
# see benchmarks/RESULTS.md ("Skull benchmark"); the mandibles ship at this resolution.
DEFAULT_TARGET_VERTICES = 12000


@dataclass(frozen=True)
class ShapeSettings:
    """How one mesh is turned into spectral operators (all of it enters the cache key)."""

    n_basis: int = 128  # Laplace-Beltrami eigenpairs kept
    n_wks: int = 256  # WKS energies
    wks_variance_factor: float = 7.0  # s = factor * (log l_max - log l_1) / n_wks
    n_complex_basis: int = 70  # connection-Laplacian eigenpairs
    laplacian: str = "cotan"  # "cotan" (manifold meshes) or "robust" (robust-laplacian)
    dtype: str = "float32"  # storage precision of dense operators
    eigen_shift: float = 1e-8  # shift-invert sigma; tiny negative offset avoids singularity

    def __post_init__(self) -> None:
        _check_choice("laplacian", self.laplacian, ("cotan", "robust"))
        _check_choice("dtype", self.dtype, ("float32", "float64"))
        for name in ("n_basis", "n_wks", "n_complex_basis"):
            if getattr(self, name) < 1:
                raise ConfigError(f"ShapeSettings.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class NetworkConfig:
    """DiffusionNet feature extractor shape."""

    in_features: str = "wks"  # "wks" or "xyz"
    width: int = 128
    n_blocks: int = 4
    out_channels: int = 128
    mlp_hidden_layers: int = 1  # hidden layers inside each block's per-vertex MLP
    dropout: float = 0.0
    n_diffusion_basis: int = 128  # eigenpairs used by spectral diffusion
    with_gradient_features: bool = True

    def __post_init__(self) -> None:
        _check_choice("in_features", self.in_features, ("wks", "xyz"))
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"NetworkConfig.dropout must be in [0, 1), got {self.dropout}")
        if self.width < 1 or self.n_blocks < 1 or self.out_channels < 1:
            raise ConfigError("NetworkConfig.width, n_blocks and out_channels must be >= 1")


@dataclass(frozen=True)
class LossWeights:
    """Weight of every unsupervised loss term; the total is exactly the weighted sum."""

    orthogonality: float = 1.0  # ||C C^T - I||^2 over the four maps (x 1/2)
    coupling: float = 1.0  # ||C12 - C12_hat||^2 + ||C21 - C21_hat||^2
    complex_orthogonality: float = 1.0  # ||Q Q^H - I||^2
    bijectivity: float = 0.0  # ||C12 C21 - I||^2 (+ reverse); off in the authors' code
    orthogonality_form: str = "CCt"  # "CCt" (authors' code) or "CtC" (paper eq. 1)
    # "all": 1/2 sum over C12, C21, C12_hat, C21_hat (code); "main": C12 + C21 (paper eq. 1)
    orthogonality_maps: str = "all"

    def __post_init__(self) -> None:
        _check_choice("orthogonality_form", self.orthogonality_form, ("CCt", "CtC"))
        _check_choice("orthogonality_maps", self.orthogonality_maps, ("all", "main"))


@dataclass(frozen=True)
class TrainConfig:
    """Unsupervised training schedule."""

    epochs: int = 3  # measured: benchmarks/RESULTS.md (train30, 10 min on 2 cores)
    batch_shapes: int = 4  # shapes per step; all m(m-1) ordered pairs inside are used
    # 0: ceil(N(N-1) / (m(m-1))) steps, i.e. every ordered pair once per epoch on average
    steps_per_epoch: int = 0
    # Cap on the steps of an epoch when steps_per_epoch is 0 (0: no cap), so that training
    # costs the same on 100 or 10,000 shapes; train30 needs 73 steps, below the cap.
    max_steps_per_epoch: int = 100
    lr_start: float = 2e-4
    lr_end: float = 2e-6
    n_fmap_basis: int = 50  # eigenfunctions used for functional maps
    n_complex_fmap_basis: int = 40  # connection-Laplacian eigenfunctions used for Q
    fmap_lambda: float = 100.0
    resolvent_gamma: float = 0.5
    alpha_start: float = 1.0
    alpha_end: float = 100.0
    n_soft_samples: int = 1000  # vertices sampled for the soft point maps (as measured)
    mirror_probability: float = 0.5
    gradient_clip: float = 1.0
    # Held-out shapes scored with the unsupervised loss after every epoch; the model file then
    # holds the weights of the best epoch. 0: no validation (every shape trains; the measured
    # default, see benchmarks/RESULTS.md).
    validation_shapes: int = 0
    random_state: int = 0
    device: str = "auto"  # "auto", "cpu" or "cuda"
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    losses: LossWeights = field(default_factory=LossWeights)
    network: NetworkConfig = field(default_factory=NetworkConfig)

    def __post_init__(self) -> None:
        _check_choice("device", self.device, ("auto", "cpu", "cuda"))
        if self.epochs < 1 or self.batch_shapes < 2:
            raise ConfigError("TrainConfig.epochs must be >= 1 and batch_shapes >= 2")
        if self.steps_per_epoch < 0:
            raise ConfigError("TrainConfig.steps_per_epoch must be >= 0 (0: from the pairs)")
        if self.validation_shapes < 0 or self.validation_shapes == 1:
            raise ConfigError(
                "TrainConfig.validation_shapes must be 0 (none) or >= 2 (pairs are scored)"
            )
        for name in ("n_fmap_basis", "n_complex_fmap_basis", "n_soft_samples"):
            if getattr(self, name) < 1:
                raise ConfigError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class LandmarkConfig:
    """How maps become landmarks on every target."""

    n_fmap_basis: int = 35  # initial regularised map; ZoomOut then grows it
    fmap_lambda: float = 100.0
    resolvent_gamma: float = 0.5
    zoomout_to: int = 100  # <= n_fmap_basis disables ZoomOut refinement
    zoomout_step: int = 5
    zoomout_samples: int = 1000  # vertices sampled per shape for ZoomOut (0: all)
    transfer: str = "local_icp"  # a name in matching.transfer.TRANSFERS
    # Distances are fractions of the specimen size (median sqrt(surface area) of the templates;
    # 18.42 mm for the 63 dev mandibles, so 0.0814 is the 1.5 mm measured there), so any unit works.
    local_radius: float = 0.0814  # neighbourhood of the local rigid fit
    patch_radius: float = 0.0543  # template patch fitted by local ICP
    fine_patch_radius: float = 0.0272  # full-resolution patch of the last local ICP (measured)
    fine_icp_iterations: int = 20  # its iterations (0: stop at the prepared resolution)
    max_neighbors: int = 32  # template vertices per landmark in the local rigid fit
    surface: str = "auto"  # a name in matching.placement.SURFACE_MODES
    free_offset_spread: float = 0.00543  # "auto": offsets varying more than this stay free
    combine: str = "median"  # a name in matching.combine.COMBINERS
    n_templates: int = 30  # keep the 30 least distorted maps per target (0: all templates)
    preselect: int = 30  # map only the 30 spectrally closest templates (0: all; measured)
    outlier_z: float = 3.5  # robust z-score above which a spread is flagged
    outlier_min: float = 0.0271  # template estimates closer than this are never flagged
    symmetry: str = "auto"  # "auto": fix left/right-swapped maps on symmetric bones; "off"
    # pose + deform the template onto the target: "auto" (symmetric bones), "on", "off"
    extrinsic: str = "auto"
    extrinsic_keep: float = 0.3  # with extrinsic: best-fitting fraction kept (measured)
    extrinsic_samples: int = 1000  # template samples that steer the non-rigid deformation
    extrinsic_widths: tuple[float, ...] = (0.2, 0.1, 0.05)  # deformation scales, coarse to fine
    extrinsic_coverage: float = 0.5  # weight of the target pulling the template (0: one-way)
    extrinsic_steps: int = 6  # closest-point updates per deformation width (measured)
    rank_by_fit: bool = True  # with extrinsic: rank templates by the deformed fit, not the map
    n_jobs: int = -1  # worker processes (scikit-learn: -1 all available cores, -2 all but one)
    random_state: int = 0

    def __post_init__(self) -> None:
        # The method names come from their registries (one place per kind).
        from .matching.combine import COMBINERS
        from .matching.placement import SURFACE_MODES
        from .matching.transfer import TRANSFERS

        _check_choice("transfer", self.transfer, TRANSFERS.choices())
        _check_choice("surface", self.surface, SURFACE_MODES.choices())
        _check_choice("combine", self.combine, COMBINERS.choices())
        _check_choice("symmetry", self.symmetry, ("auto", "off"))
        if self.n_jobs == 0:
            raise ConfigError("LandmarkConfig.n_jobs=0: use -1 for all cores, or N >= 1")
        for name in ("n_fmap_basis", "zoomout_step", "max_neighbors"):
            if getattr(self, name) < 1:
                raise ConfigError(f"LandmarkConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.zoomout_to < 0:
            raise ConfigError(
                f"LandmarkConfig.zoomout_to must be >= 0 (0 or <= n_fmap_basis: no ZoomOut), "
                f"got {self.zoomout_to}"
            )
        if self.n_templates < 0 or self.zoomout_samples < 0 or self.preselect < 0:
            raise ConfigError(
                "LandmarkConfig.n_templates, preselect and zoomout_samples must be >= 0 (0: all)"
            )
        _check_choice("extrinsic", self.extrinsic, ("auto", "on", "off"))
        if self.extrinsic_steps < 1:
            raise ConfigError(
                f"LandmarkConfig.extrinsic_steps must be >= 1, got {self.extrinsic_steps}"
            )
        if self.extrinsic_samples < 3:
            raise ConfigError(
                f"LandmarkConfig.extrinsic_samples must be >= 3, got {self.extrinsic_samples}"
            )
        widths = tuple(self.extrinsic_widths)
        if not widths or not all(
            isinstance(w, int | float) and not isinstance(w, bool) and 0.0 < w < 1.0 for w in widths
        ):
            raise ConfigError(
                f"LandmarkConfig.extrinsic_widths={self.extrinsic_widths!r}: a non-empty list of "
                "fractions of the specimen size, each between 0 and 1"
            )
        object.__setattr__(self, "extrinsic_widths", tuple(float(w) for w in widths))
        if not 0.0 <= self.extrinsic_coverage <= 10.0:
            raise ConfigError(
                f"LandmarkConfig.extrinsic_coverage={self.extrinsic_coverage!r} must be in "
                "[0, 10] (0: the template only has to lie on the target)"
            )
        if not 0.0 < self.extrinsic_keep <= 1.0:
            raise ConfigError(
                f"LandmarkConfig.extrinsic_keep={self.extrinsic_keep!r} must be in (0, 1]"
            )
        if self.fine_icp_iterations < 0:
            raise ConfigError(
                f"LandmarkConfig.fine_icp_iterations must be >= 0 (0: off), "
                f"got {self.fine_icp_iterations}"
            )
        for name in (
            "local_radius",
            "patch_radius",
            "fine_patch_radius",
            "free_offset_spread",
            "outlier_min",
        ):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ConfigError(
                    f"LandmarkConfig.{name}={value!r}: a fraction of the specimen size, "
                    "expected between 0 and 1"
                )


@dataclass(frozen=True)
class RunConfig:
    """Settings of ``morphvq run``: one section per stage it runs (``morphvq config run``)."""

    prepare: ShapeSettings = field(default_factory=ShapeSettings)
    train: TrainConfig = field(default_factory=TrainConfig)
    landmark: LandmarkConfig = field(default_factory=LandmarkConfig)


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name}={value!r} is not one of {', '.join(map(repr, allowed))}")


def config_to_dict(config: Any) -> dict[str, Any]:
    """Nested plain dict of a config dataclass (JSON/YAML serialisable: tuples become lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, dict):
            return {key: plain(item) for key, item in value.items()}
        if isinstance(value, list | tuple):
            return [plain(item) for item in value]
        return value

    return plain(dataclasses.asdict(config))


def config_from_dict(cls: type[T], data: dict[str, Any], source: str = "config") -> T:
    """Build ``cls`` from ``data``, recursing into nested dataclasses; unknown keys are errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping for {cls.__name__}, got {type(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {unknown} for {cls.__name__}; allowed: {sorted(fields)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        default = fields[name].default_factory  # type: ignore[misc]
        nested = default() if default is not dataclasses.MISSING else fields[name].default
        if dataclasses.is_dataclass(nested):
            if not isinstance(value, dict):
                raise ConfigError(
                    f"{source}: {name} must be a mapping of {type(nested).__name__} keys, "
                    f"got {value!r}"
                )
            kwargs[name] = config_from_dict(type(nested), value, f"{source}.{name}")
        else:
            kwargs[name] = _checked_value(hints.get(name), value, f"{source}: {name}")
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
    except ConfigError as exc:  # a range check: name the file as the type checks do
        raise ConfigError(f"{source}: {exc}") from None


_TYPE_WORDS = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _checked_value(expected: Any, value: Any, where: str) -> Any:
    """``value`` if it has the field's type (ints stay ints: 2.5 is no epoch count)."""
    if expected not in _TYPE_WORDS:
        return value
    ok = (
        isinstance(value, bool)
        if expected is bool
        else (
            isinstance(value, int | float) and not isinstance(value, bool)
            if expected is float
            else isinstance(value, expected) and not isinstance(value, bool)
        )
    )
    if not ok:
        raise ConfigError(
            f"{where} must be {_TYPE_WORDS[expected]}, got {value!r} ({type(value).__name__})"
        )
    return float(value) if expected is float else value


def load_yaml_config(cls: type[T], path: str | Path) -> T:
    """Read ``cls`` from a YAML (or JSON) file, rejecting unknown keys."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from exc
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from None
    return config_from_dict(cls, data or {}, str(path))
