"""Move landmarks from a template to a target through a vertex correspondence.

Everything happens in each mesh's own frame (mm) and is vectorised across landmarks (and across
templates, through leading axes). Strategies:

- ``"vertex"``: snap the landmark to its nearest template vertex and take that vertex's image;
- ``"barycentric"``: the landmark's barycentric weights on its template triangle applied to the
  images of the triangle's corners, projected onto the target surface;
- ``"local_rigid"``: a weighted rigid (Kabsch) fit from the template vertices within
  ``radius_mm`` of the landmark to their images, applied to the exact landmark point and
  projected onto the target surface.
- ``"local_icp"``: the local rigid fit, then refined by a few iterations of trimmed ICP of the
  template's surface patch around the landmark against the target surface, with the map's
  correspondences kept as an anchor. The map fixes the coarse placement; the geometry of the
  patch removes the map's local, systematic sliding. When the template and the target have
  full-resolution vertices (``prepare`` keeps them when it decimates), a last, damped
  point-to-plane ICP of a smaller full-resolution patch against the full-resolution target
  follows: the fine detail that experts place landmarks on (suture ends, foramina, process
  tips) is gone at 12,000 vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..registry import Registry
from .surface import MeshSurface, SurfacePoint

__all__ = [
    "TRANSFERS",
    "FineSurface",
    "TransferOptions",
    "TemplateLandmarks",
    "weighted_rigid_fit",
    "apply_rigid",
    "transfer_landmarks",
]

#: name -> ``f(template, mapped_mm, options: TransferOptions) -> (..., L, 3) points``
TRANSFERS = Registry("transfer")


def check_transfer(transfer: str) -> None:
    TRANSFERS.check(transfer)


@dataclass(frozen=True)
class FineSurface:
    """A target's full-resolution surface as the last local ICP uses it: its vertices' tree
    and their unit normals (area-weighted over the incident triangles)."""

    tree: cKDTree
    normals: np.ndarray

    @classmethod
    def from_mesh(cls, vertices: np.ndarray, faces: np.ndarray) -> FineSurface:
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        triangles = vertices[faces]
        # The cross product's length is twice the area: summing it weights by area.
        face_normals = np.cross(
            triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
        )
        normals = np.zeros_like(vertices)
        for corner in range(3):
            np.add.at(normals, faces[:, corner], face_normals)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        return cls(cKDTree(vertices), normals / np.maximum(length, 1e-300))


@dataclass(frozen=True)
class TransferOptions:
    """Settings a transfer method may use (each ignores what it does not need)."""

    robust_iterations: int = 1
    target_tree: cKDTree | None = None
    icp_iterations: int = 8
    icp_anchor: float = 0.3
    fine: FineSurface | None = None
    fine_iterations: int = 20


@dataclass(frozen=True)
class TemplateLandmarks:
    """Per-template landmark geometry, computed once and reused for every target.

    Attributes
    ----------
    landmarks_mm : (L, 3) float64
        The exact landmark points.
    nearest_vertex : (L,) int64
    surface : SurfacePoint
        The landmarks projected on the template surface (triangle + barycentric weights).
    corner_vertices : (L, 3) int64
        Template vertices at the corners of each landmark's triangle.
    neighborhood : (L, m) int64
        Template vertices within ``radius_mm`` of each landmark (at most ``m``, padded with the
        nearest vertex).
    neighborhood_weights : (L, m) float64
        Fit weights, 0 on padding.
    neighborhood_mm : (L, m, 3) float64
        Template positions of the neighbourhood vertices.
    query_vertices : (q,) int64
        Every template vertex the strategies need mapped (sorted, unique).
    patch_mm : (L, p, 3) float64
        Template surface points around each landmark for ICP refinement (padded by repeats).
    patch_weights : (L, p) float64
        1 on real patch points, 0 on padding.
    surface_offset_mm : (L,) float64
        Signed distance of each landmark from the template surface along the outward normal
        (experts place some landmarks just beyond a thin edge or inside a notch).
    fine_patches : tuple of ((L, r, 3), (L, r)) float64 pairs
        Full-resolution template vertices around each landmark (padded, weights 0 on padding)
        for the last, full-resolution ICP, coarse to fine: twice the fine radius, then the
        fine radius; empty without a full-resolution mesh.
    """

    landmarks_mm: np.ndarray
    nearest_vertex: np.ndarray
    surface: SurfacePoint
    corner_vertices: np.ndarray
    neighborhood: np.ndarray
    neighborhood_weights: np.ndarray
    neighborhood_mm: np.ndarray
    query_vertices: np.ndarray
    patch_mm: np.ndarray | None = None
    patch_weights: np.ndarray | None = None
    surface_offset_mm: np.ndarray | None = None
    fine_patches: tuple = ()

    @classmethod
    def build(
        cls,
        vertices_mm: np.ndarray,
        faces: np.ndarray,
        landmarks_mm: np.ndarray,
        radius_mm: float = 1.5,
        max_neighbors: int = 48,
        random_state: int = 0,
        patch_radius_mm: float = 1.0,
        max_patch: int = 96,
        fine_vertices_mm: np.ndarray | None = None,
        fine_patch_radius_mm: float = 0.5,
        max_fine_patch: int = 256,
    ) -> TemplateLandmarks:
        """Locate landmarks on the template and gather their neighbourhoods.

        Parameters
        ----------
        vertices_mm : (n, 3) float
        faces : (f, 3) int
        landmarks_mm : (L, 3) float
        radius_mm : float
            Neighbourhood radius of the local rigid fit.
        max_neighbors : int
            Neighbourhoods larger than this are subsampled (seeded by ``random_state``); the
            nearest vertex is always kept.
        random_state : int
        patch_radius_mm, max_patch : float, int
            Surface patch of the local ICP (``"local_icp"``).
        fine_vertices_mm : (n_full, 3) float, optional
            The template's full-resolution vertices (same frame): their patches within
            ``2 * fine_patch_radius_mm``, then ``fine_patch_radius_mm`` (at most
            ``max_fine_patch`` points each) drive the last ICP.
        """
        vertices_mm = np.asarray(vertices_mm, dtype=np.float64)
        landmarks_mm = np.asarray(landmarks_mm, dtype=np.float64).reshape(-1, 3)
        tree = cKDTree(vertices_mm)
        _, nearest = tree.query(landmarks_mm)
        template_surface = MeshSurface(vertices_mm, faces)
        on_surface, surface, _ = template_surface.project(landmarks_mm)
        offset = np.einsum(
            "ld,ld->l", landmarks_mm - on_surface, template_surface.face_normals(surface.face)
        )
        rng = np.random.default_rng(random_state)
        width = max(1, int(max_neighbors))
        neighborhood = np.repeat(np.asarray(nearest, dtype=np.int64)[:, None], width, axis=1)
        weights = np.zeros((len(landmarks_mm), width))
        for row, ball in enumerate(tree.query_ball_point(landmarks_mm, r=radius_mm)):
            others = np.setdiff1d(np.asarray(ball, dtype=np.int64), [nearest[row]])
            if len(others) > width - 1:
                others = np.sort(rng.choice(others, size=width - 1, replace=False))
            chosen = np.concatenate([[nearest[row]], others])
            neighborhood[row, : len(chosen)] = chosen
            weights[row, : len(chosen)] = 1.0
        patch, patch_weights = _surface_patches(
            vertices_mm, tree, landmarks_mm, vertices_mm[nearest], patch_radius_mm, max_patch, rng
        )
        fine_patches = ()
        if fine_vertices_mm is not None:
            fine = np.asarray(fine_vertices_mm, dtype=np.float64)
            fine_tree = cKDTree(fine)
            fine_nearest = fine[fine_tree.query(landmarks_mm)[1]]
            fine_patches = tuple(
                _surface_patches(
                    fine, fine_tree, landmarks_mm, fine_nearest, radius, max_fine_patch, rng
                )
                for radius in (2.0 * fine_patch_radius_mm, fine_patch_radius_mm)
            )
        corners = surface.corners(faces)
        query = np.unique(np.concatenate([nearest, corners.ravel(), neighborhood.ravel()]))
        return cls(
            landmarks_mm=landmarks_mm,
            nearest_vertex=np.asarray(nearest, dtype=np.int64),
            surface=surface,
            corner_vertices=corners.astype(np.int64),
            neighborhood=neighborhood,
            neighborhood_weights=weights,
            neighborhood_mm=vertices_mm[neighborhood],
            query_vertices=query.astype(np.int64),
            patch_mm=patch,
            patch_weights=patch_weights,
            surface_offset_mm=offset,
            fine_patches=fine_patches,
        )

    def local_index(self, vertex_indices: np.ndarray) -> np.ndarray:
        """Positions of template vertex indices inside ``query_vertices``."""
        return np.searchsorted(self.query_vertices, vertex_indices)


def _surface_patches(vertices, tree, landmarks, fallback, radius, size, rng):
    """Vertices within ``radius`` of each landmark, (L, size, 3), padded with ``fallback``."""
    patch = np.repeat(np.asarray(fallback)[:, None, :], max(1, int(size)), axis=1)
    weights = np.zeros(patch.shape[:2])
    for row, ball in enumerate(tree.query_ball_point(landmarks, r=radius)):
        ball = np.asarray(ball, dtype=np.int64)
        if len(ball) > patch.shape[1]:
            ball = np.sort(rng.choice(ball, size=patch.shape[1], replace=False))
        patch[row, : len(ball)] = vertices[ball]
        weights[row, : len(ball)] = 1.0
    return patch, weights


def weighted_rigid_fit(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation taking ``source`` onto ``target`` (Kabsch).

    Parameters
    ----------
    source, target : (..., m, 3) float
    weights : (..., m) float, optional
        Non-negative; each fit needs some positive weight.

    Returns
    -------
    rotation : (..., 3, 3) float64, proper (determinant +1)
    translation : (..., 3) float64
        ``target ~ source @ rotation.T + translation``.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if weights is None:
        weights = np.ones(source.shape[:-1])
    weights = np.asarray(weights, dtype=np.float64)
    total = np.maximum(weights.sum(-1, keepdims=True), 1e-300)
    normalized = weights / total
    source_mean = np.einsum("...m,...md->...d", normalized, source)
    target_mean = np.einsum("...m,...md->...d", normalized, target)
    cross = np.einsum(
        "...m,...mi,...mj->...ij",
        normalized,
        source - source_mean[..., None, :],
        target - target_mean[..., None, :],
    )
    u, _, vt = np.linalg.svd(cross)
    sign = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    sign = np.where(sign == 0, 1.0, sign)
    correction = np.ones(cross.shape[:-2] + (3,))
    correction[..., 2] = sign
    rotation = np.swapaxes(vt, -1, -2) @ (correction[..., :, None] * np.swapaxes(u, -1, -2))
    translation = target_mean - np.einsum("...ij,...j->...i", rotation, source_mean)
    return rotation, translation


def apply_rigid(rotation: np.ndarray, translation: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``rotation @ point + translation`` for each (..., 3) point."""
    return np.einsum("...ij,...j->...i", rotation, points) + translation


def transfer_landmarks(
    template: TemplateLandmarks,
    mapped_mm: np.ndarray,
    transfer: str = "local_rigid",
    target_surface: MeshSurface | None = None,
    robust_iterations: int = 1,
    target_tree: cKDTree | None = None,
    icp_iterations: int = 8,
    icp_anchor: float = 0.3,
    fine: FineSurface | None = None,
    fine_iterations: int = 20,
) -> np.ndarray:
    """Landmarks of one template placed on a target, given where its query vertices map.

    Parameters
    ----------
    template : TemplateLandmarks
    mapped_mm : (..., q, 3) float
        Target positions (mm) of ``template.query_vertices`` under the correspondence; leading
        axes (e.g. several targets) are carried through.
    transfer : str, a name in :data:`TRANSFERS`
    target_surface : MeshSurface, optional
        When given (and no leading axes), results are projected onto it; ``"vertex"`` results
        already lie on vertices.
    robust_iterations : int
        Local rigid only: refits that down-weight correspondences whose residual exceeds three
        times the median residual of their neighbourhood.
    target_tree : scipy.spatial.cKDTree, optional
        KD-tree of the target vertices (mm); required by ``"local_icp"``.
    icp_iterations : int
    icp_anchor : float
        Weight of the map's correspondences relative to the ICP pairs in each refit.
    fine : FineSurface, optional
        The target's full-resolution surface: ``"local_icp"`` then ends with
        ``fine_iterations`` of point-to-plane ICP of the template's full-resolution patches
        against it (when the template has them).

    Returns
    -------
    (..., L, 3) float64

    Raises
    ------
    ValueError
        For an unknown ``transfer``.
    """
    options = TransferOptions(
        robust_iterations, target_tree, icp_iterations, icp_anchor, fine, fine_iterations
    )
    points = TRANSFERS[transfer](template, np.asarray(mapped_mm, dtype=np.float64), options)
    if target_surface is not None and points.ndim == 2:
        points = target_surface.project(points)[0]
    return points


@TRANSFERS.register("vertex", "the image of the landmark's nearest template vertex")
def _vertex_transfer(template, mapped_mm, options):
    return mapped_mm[..., template.local_index(template.nearest_vertex), :]


@TRANSFERS.register("barycentric", "the images of its face's corners, barycentric weights")
def _barycentric_transfer(template, mapped_mm, options):
    corners = mapped_mm[..., template.local_index(template.corner_vertices), :]
    return np.einsum("lk,...lkd->...ld", template.surface.barycentric, corners)


def _local_fit(template, mapped_mm, options):
    """Robust rigid fit of each landmark's template neighbourhood onto its image."""
    images = mapped_mm[..., template.local_index(template.neighborhood), :]  # (..., L, m, 3)
    source = np.broadcast_to(template.neighborhood_mm, images.shape)
    weights = np.broadcast_to(template.neighborhood_weights, images.shape[:-1]).copy()
    rotation, translation = weighted_rigid_fit(source, images, weights)
    for _ in range(max(0, int(options.robust_iterations))):
        predicted = apply_rigid(rotation[..., None, :, :], translation[..., None, :], source)
        residual = np.linalg.norm(predicted - images, axis=-1)
        masked = np.where(weights > 0, residual, np.nan)
        typical = np.nanmedian(masked, axis=-1, keepdims=True)
        weights = np.where(residual <= 3.0 * typical + 1e-9, weights, 0.0)
        rotation, translation = weighted_rigid_fit(source, images, weights)
    return rotation, translation, source, images, weights


@TRANSFERS.register("local_rigid", "a rigid fit of the landmark's neighbourhood to its image")
def _local_rigid_transfer(template, mapped_mm, options):
    rotation, translation, *_ = _local_fit(template, mapped_mm, options)
    return apply_rigid(rotation, translation, template.landmarks_mm)


@TRANSFERS.register("local_icp", "local_rigid, then ICP of the landmark's patch onto the target")
def _local_icp_transfer(template, mapped_mm, options):
    rotation, translation, source, images, weights = _local_fit(template, mapped_mm, options)
    if options.target_tree is None or images.ndim != 3:
        raise ValueError("local_icp needs target_tree and one target (no leading axes)")
    rotation, translation = _refine_icp(
        template.patch_mm,
        template.patch_weights,
        source,
        images,
        weights,
        rotation,
        translation,
        options.target_tree,
        options.icp_iterations,
        options.icp_anchor,
    )
    if options.fine is not None and options.fine_iterations > 0:
        # Coarse to fine: half the iterations on the wide patch (the prepared resolution's
        # patch radius), then all of them on the fine one. Skull probe (RESULTS.md, "Full
        # resolution"): 0.206 mm with the fine patch alone, 0.202 with the wide one first.
        last = len(template.fine_patches) - 1
        for stage, (patch, patch_weights) in enumerate(template.fine_patches):
            rotation, translation = _refine_point_to_plane(
                patch,
                patch_weights,
                rotation,
                translation,
                options.fine,
                options.fine_iterations if stage == last else options.fine_iterations // 2,
            )
    return apply_rigid(rotation, translation, template.landmarks_mm)


def _refine_icp(
    patch, patch_weights, source, images, weights, rotation, translation, tree, iterations, anchor
):
    """Trimmed point-to-point ICP of each landmark's ``patch`` (L, p, 3) onto ``tree``'s points.

    Each refit is one weighted Kabsch over the ICP pairs (patch point -> nearest target vertex,
    the farthest 20% dropped) and the map's own pairs weighted by ``anchor``, so that in flat
    regions, where ICP alone would slide, the map still holds the patch in place.
    """
    n_landmarks, n_patch, _ = patch.shape
    anchor_weights = weights * (anchor * n_patch / np.maximum(weights.sum(-1, keepdims=True), 1e-9))
    both_source = np.concatenate([patch, source], axis=1)
    for _ in range(max(0, int(iterations))):
        moved = apply_rigid(rotation[:, None], translation[:, None], patch)
        distance, nearest = tree.query(moved.reshape(-1, 3))
        distance = distance.reshape(n_landmarks, n_patch)
        matched = tree.data[nearest].reshape(n_landmarks, n_patch, 3)
        real = patch_weights > 0
        ordered = np.sort(np.where(real, distance, np.inf), axis=1)
        rank = np.maximum(np.floor(0.8 * (real.sum(1) - 1)).astype(np.int64), 0)
        cutoff = ordered[np.arange(n_landmarks), rank][:, None]
        icp_weights = np.where((patch_weights > 0) & (distance <= cutoff), 1.0, 0.0)
        rotation, translation = weighted_rigid_fit(
            both_source,
            np.concatenate([matched, images], axis=1),
            np.concatenate([icp_weights, anchor_weights], axis=1),
        )
    return rotation, translation


#: Damping of each point-to-plane step, relative to the patch's size. Skulls, 7 targets each
#: from the other 20, WKS, full-resolution patches of 0.0272 x the size (RESULTS.md, "Full
#: resolution"): 0.221 mm without the full-resolution step; point-to-point ICP 0.211 (20
#: iterations; 50: 0.210); point-to-plane, 20 iterations, damped 0.1: 0.207, 0.3: 0.206,
#: 1: 0.209.
FINE_DAMPING = 0.3


def _refine_point_to_plane(patch, patch_weights, rotation, translation, fine, iterations, keep=0.8):
    """Damped point-to-plane ICP of each landmark's ``patch`` (L, p, 3) onto ``fine``.

    Point-to-point ICP on a dense surface slides slowly (each step only moves the patch by a
    fraction of the spacing-limited pull); point-to-plane steps solve for the motion that puts
    each patch point on the tangent plane of its closest target vertex, so detail locks in
    within a few steps. Each step is the linearised rigid motion (small rotation about the
    patch centre, translation) of a 6 x 6 damped least-squares system, the farthest
    ``1 - keep`` pairs dropped; the damping (:data:`FINE_DAMPING`, in units of the patch's
    own spread) keeps flat patches, which do not constrain sliding, from drifting.
    """
    n_landmarks, n_patch, _ = patch.shape
    real = patch_weights > 0
    count = np.maximum(real.sum(1), 1)
    mean = (patch_weights[..., None] * patch).sum(1) / count[:, None]
    spread = np.sum(patch_weights[..., None] * (patch - mean[:, None]) ** 2, axis=(1, 2)) / count
    tree, target_normals = fine.tree, fine.normals
    for _ in range(max(0, int(iterations))):
        moved = apply_rigid(rotation[:, None], translation[:, None], patch)
        distance, nearest = tree.query(moved.reshape(-1, 3))
        distance = distance.reshape(n_landmarks, n_patch)
        closest = tree.data[nearest].reshape(moved.shape)
        normal = target_normals[nearest].reshape(moved.shape)
        ordered = np.sort(np.where(real, distance, np.inf), axis=1)
        rank = np.maximum(np.floor(keep * (real.sum(1) - 1)).astype(np.int64), 0)
        cutoff = ordered[np.arange(n_landmarks), rank][:, None]
        weight = np.where(real & (distance <= cutoff), 1.0, 0.0)
        centre = (weight[..., None] * moved).sum(1) / np.maximum(weight.sum(1), 1)[:, None]
        rows = np.concatenate([np.cross(moved - centre[:, None], normal), normal], axis=2)
        gap = -np.einsum("lpd,lpd->lp", moved - closest, normal)
        normal_matrix = np.einsum("lp,lpi,lpj->lij", weight, rows, rows)
        right = np.einsum("lp,lpi,lp->li", weight, rows, gap)
        damping = (
            FINE_DAMPING
            * weight.sum(1)[:, None]
            * np.concatenate(
                [np.repeat(spread[:, None], 3, axis=1), np.ones((n_landmarks, 3))], axis=1
            )
        )
        system = normal_matrix + (damping[..., None] + 1e-12) * np.eye(6)
        step = np.linalg.solve(system, right[..., None])[..., 0]
        turn = _rotation_matrices(step[:, :3])
        # x -> turn (x - centre) + centre + shift, after the current motion.
        rotation = turn @ rotation
        translation = np.einsum("lij,lj->li", turn, translation - centre) + centre + step[:, 3:]
    return rotation, translation


def _rotation_matrices(vectors: np.ndarray) -> np.ndarray:
    """Rodrigues: (L, 3) rotation vectors -> (L, 3, 3) rotation matrices."""
    angle = np.linalg.norm(vectors, axis=1)
    axis = vectors / np.maximum(angle, 1e-300)[:, None]
    cross = np.zeros((len(vectors), 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    cross = cross - np.swapaxes(cross, 1, 2)
    sine, cosine = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + sine * cross + (1.0 - cosine) * cross @ cross
