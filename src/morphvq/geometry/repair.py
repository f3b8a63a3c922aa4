"""Repairs that turn a scanned or segmented mesh into one the spectral pipeline can use.

Each step records what it changed and why (a :class:`Repair`, also logged), and vertices are
never merged or renumbered silently: ``vertex_map`` relates every output vertex to its input
row, so landmark vertex indices can be carried across the repair.

Why one module of about 620 lines: the repair pipeline, whose steps run in a fixed order and share one report; prepare_mesh stays with it because it is that pipeline run around decimation (and the workflow imports it from here).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from ..errors import MeshError
from ..io.mesh_arrays import validate_mesh_arrays
from .decimate import decimate_to_vertices
from .mesh_check import (
    MeshReport,
    check_mesh,
    degenerate_face_mask,
    edge_table,
    face_areas,
    face_components,
    face_keys,
    vertex_fans,
)

__all__ = ["Repair", "RepairResult", "PreparedMesh", "repair_mesh", "prepare_mesh"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Repair:
    """One change made to a mesh: which step, why, and how many elements it touched."""

    step: str
    reason: str
    count: int


@dataclass(frozen=True)
class RepairResult:
    """A repaired mesh and the record of how it was obtained.

    Attributes
    ----------
    vertices : (n_new, 3) float64
    faces : (m_new, 3) int64
    repairs : tuple of Repair
        In the order they were applied; empty when the mesh needed nothing.
    vertex_map : (n_new,) int64
        Input row of each output vertex, or -1 for a vertex the repair created.
    """

    vertices: np.ndarray
    faces: np.ndarray
    repairs: tuple[Repair, ...]
    vertex_map: np.ndarray


@dataclass(frozen=True)
class PreparedMesh:
    """Result of :func:`prepare_mesh`: the usable mesh plus reports before and after.

    ``vertex_map`` is None when the mesh was decimated, because decimation moves vertices;
    ``full_vertices`` and ``full_faces`` then hold the repaired mesh before decimation (the
    last local ICP of landmarking uses its detail), None otherwise.
    """

    vertices: np.ndarray
    faces: np.ndarray
    report_before: MeshReport
    report_after: MeshReport
    repairs: tuple[Repair, ...]
    vertex_map: np.ndarray | None
    full_vertices: np.ndarray | None = None
    full_faces: np.ndarray | None = None


class _State:
    """Mutable working copy used only inside :func:`repair_mesh`."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, where: str) -> None:
        self.vertices = vertices
        self.faces = faces
        self.vertex_map = np.arange(len(vertices), dtype=np.int64)
        self.repairs: list[Repair] = []
        self.where = where

    def record(self, step: str, reason: str, count: int, level: int = logging.INFO) -> None:
        self.repairs.append(Repair(step=step, reason=reason, count=int(count)))
        logger.log(level, "%s: %s", self.where, reason)

    def keep_faces(self, keep: np.ndarray) -> None:
        self.faces = self.faces[keep]

    def compact(self) -> int:
        """Drop vertices no face uses; returns how many were dropped."""
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.reshape(-1)] = True
        n_unused = int(np.count_nonzero(~used))
        if n_unused:
            remap = np.cumsum(used) - 1
            self.vertices = self.vertices[used]
            self.vertex_map = self.vertex_map[used]
            self.faces = remap[self.faces]
        return n_unused

    def fail(self, reason: str) -> MeshError:
        return MeshError(f"{self.where}: {reason}")


def _drop_bad_elements(state: _State) -> None:
    nonfinite = ~np.all(np.isfinite(state.vertices), axis=1)
    if np.any(nonfinite):
        touching = np.any(nonfinite[state.faces], axis=1)
        state.keep_faces(~touching)
        state.record(
            "nonfinite_vertices",
            f"{np.count_nonzero(nonfinite)} vertices have NaN/inf coordinates; removed them and "
            f"the {np.count_nonzero(touching)} faces using them",
            np.count_nonzero(nonfinite),
        )
    degenerate = degenerate_face_mask(state.vertices, state.faces)
    if np.any(degenerate):
        state.keep_faces(~degenerate)
        state.record(
            "degenerate_faces",
            f"removed {np.count_nonzero(degenerate)} degenerate faces "
            "(repeated vertex or zero area)",
            np.count_nonzero(degenerate),
        )
    if len(state.faces):
        _drop_duplicate_faces(state)


def _drop_duplicate_faces(state: _State) -> None:
    """Keep one copy of repeated faces; a pair with opposite windings cancels out entirely.

    Marching cubes can emit a triangle and its reverse (a zero-thickness membrane); keeping
    either copy would leave three faces on its edges, removing both restores the surface.
    """
    faces = state.faces
    keys, first, inverse = np.unique(face_keys(faces), return_index=True, return_inverse=True)
    if len(keys) == len(faces):
        return
    start = np.argmin(faces, axis=1)[:, None]
    rotated = np.take_along_axis(faces, (start + np.arange(3)) % 3, axis=1)
    winding = np.where(rotated[:, 1] < rotated[:, 2], 1, -1)
    net = np.bincount(inverse, weights=winding, minlength=len(keys))
    # Per group keep the first face whose winding agrees with the net; none when net is 0.
    agrees = winding == np.sign(net[inverse])
    candidate = np.where(agrees, np.arange(len(faces)), len(faces))
    chosen = np.full(len(keys), len(faces))
    np.minimum.at(chosen, inverse, candidate)
    keep = np.zeros(len(faces), dtype=bool)
    keep[chosen[chosen < len(faces)]] = True
    n_removed = len(faces) - int(np.count_nonzero(keep))
    n_cancelled = int(np.count_nonzero(net == 0))
    state.keep_faces(keep)
    state.record(
        "duplicate_faces",
        f"removed {n_removed} duplicate faces ({n_cancelled} opposite-winding pairs cancelled)",
        n_removed,
    )


def _resolve_non_manifold_edges(state: _State) -> None:
    """Keep two faces on every edge used by three or more, dropping the fewest faces.

    Of the faces on such an edge, the kept pair traverses the edge in opposite directions (a
    consistently oriented sheet) and bends least (largest dot product of the unit normals,
    i.e. the smoothest continuation); the others are dropped. The holes this leaves are small
    (one or two triangles wide) and are closed by hole filling afterwards. Permissive and
    dependency-free, unlike a full remesh: nothing else of the surface moves.
    """
    faces = state.faces
    _, counts, half_edge_to_edge = edge_table(faces)
    bad = np.flatnonzero(counts > 2)
    if bad.size == 0:
        return
    flat_edge = half_edge_to_edge.reshape(-1)
    half_edges = np.flatnonzero(np.isin(flat_edge, bad))
    order = half_edges[np.argsort(flat_edge[half_edges], kind="stable")]
    edge_of = flat_edge[order]
    splits = np.flatnonzero(np.diff(edge_of)) + 1
    corners = state.vertices[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norms = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(norms > 0, norms, 1.0)
    starts = faces.reshape(-1)
    ends = faces[:, [1, 2, 0]].reshape(-1)
    drop = np.zeros(len(faces), dtype=bool)
    for group in np.split(order, splits):
        face_ids = group // 3
        forward = starts[group] < ends[group]
        dots = normals[face_ids] @ normals[face_ids].T
        # A pair with opposite traversal directions agrees in orientation: prefer it.
        opposite = forward[:, None] != forward[None, :]
        score = np.where(opposite, dots, dots - 4.0)
        np.fill_diagonal(score, -np.inf)
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        others = np.setdiff1d(face_ids, face_ids[[i, j]])
        drop[others] = True
    n_dropped = int(np.count_nonzero(drop))
    area = face_areas(state.vertices, faces)
    lost = float(area[drop].sum() / max(area.sum(), 1e-300))
    state.keep_faces(~drop)
    state.record(
        "non_manifold_edges",
        f"{bad.size} edges were used by 3+ faces; dropped {n_dropped} faces ({lost:.3%} of the "
        "area) so that each keeps the two faces forming the smoothest oriented sheet",
        n_dropped,
    )


def _split_non_manifold_vertices(state: _State) -> None:
    """Give each extra fan of a pinched vertex its own copy of the vertex."""
    fans = vertex_fans(state.faces, len(state.vertices)).reshape(-1)
    corners = state.faces.reshape(-1)
    n_fans = int(fans.max()) + 1
    keys, inverse = np.unique(corners * n_fans + fans, return_inverse=True)
    pair_vertex = keys // n_fans
    is_first = np.ones(len(keys), dtype=bool)
    is_first[1:] = pair_vertex[1:] != pair_vertex[:-1]
    n_extra = int(np.count_nonzero(~is_first))
    if n_extra == 0:
        return
    new_index = np.where(is_first, pair_vertex, len(state.vertices) + np.cumsum(~is_first) - 1)
    state.faces = new_index[inverse.reshape(-1)].reshape(-1, 3)
    copied = pair_vertex[~is_first]
    state.vertices = np.concatenate([state.vertices, state.vertices[copied]])
    state.vertex_map = np.concatenate([state.vertex_map, state.vertex_map[copied]])
    state.record(
        "non_manifold_vertices",
        f"split {len(np.unique(copied))} non-manifold vertices where separate sheets touch "
        f"({n_extra} copies added)",
        len(np.unique(copied)),
    )


def _drop_small_components(state: _State, min_fraction: float) -> None:
    """Drop fragments below ``min_fraction`` of the area; keep (and warn about) large parts.

    The biggest piece is not always the specimen (a stray scan table or a detached bone can
    have more area), so no large part is ever removed silently: every component holding at
    least ``min_fraction`` of the total area is kept, and a warning says so when there are
    several. Landmarked templates are checked against the kept surface later.
    """
    n_components, labels = face_components(state.faces, len(state.vertices))
    if n_components <= 1:
        return
    areas = np.bincount(labels, weights=face_areas(state.vertices, state.faces))
    fractions = areas / areas.sum()
    keep_component = fractions >= min_fraction
    keep_component[int(np.argmax(areas))] = True
    n_dropped = int(np.count_nonzero(~keep_component))
    if n_dropped:
        state.keep_faces(keep_component[labels])
        state.record(
            "small_components",
            f"removed {n_dropped} of {n_components} components, each under "
            f"{min_fraction:.0%} of the area ({fractions[~keep_component].sum():.2%} of the "
            "area in all)",
            n_dropped,
        )
    n_large = int(np.count_nonzero(keep_component))
    if n_large > 1:
        shares = ", ".join(f"{f:.0%}" for f in np.sort(fractions[keep_component])[::-1])
        state.record(
            "large_components",
            f"kept {n_large} large separate pieces ({shares} of the area); check that they all "
            "belong to the specimen (a stray piece distorts the correspondences)",
            n_large,
            level=logging.WARNING,
        )


def _orient_consistently(state: _State) -> None:
    """Flip faces so neighbours agree, using the orientation double cover of the face graph."""
    faces = state.faces
    n_faces = len(faces)
    _, counts, half_edge_to_edge = edge_table(faces)
    flat_edge = half_edge_to_edge.reshape(-1)
    half_edges = np.flatnonzero((flat_edge >= 0) & (counts[np.maximum(flat_edge, 0)] == 2))
    order = half_edges[np.argsort(flat_edge[half_edges], kind="stable")]
    first, second = order[0::2], order[1::2]
    same_direction = faces.reshape(-1)[first] == faces.reshape(-1)[second]
    if not np.any(same_direction):
        return
    face_1, face_2 = first // 3, second // 3
    # Node f means "face f as given", node f + n_faces means "face f flipped".
    rows = np.concatenate([face_1, face_1 + n_faces])
    cols = np.concatenate(
        [
            np.where(same_direction, face_2 + n_faces, face_2),
            np.where(same_direction, face_2, face_2 + n_faces),
        ]
    )
    graph = sparse.coo_matrix(
        (np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(2 * n_faces, 2 * n_faces)
    )
    _, labels = connected_components(graph, directed=False)
    as_given, flipped = labels[:n_faces], labels[n_faces:]
    if np.any(as_given == flipped):
        state.record(
            "orientation",
            "surface is non-orientable (Moebius-like); face orientation left as is",
            int(np.count_nonzero(as_given == flipped)),
            level=logging.WARNING,
        )
        return
    pair = np.minimum(as_given, flipped)
    in_low = as_given == pair
    votes_low = np.bincount(pair, weights=in_low, minlength=labels.max() + 1)
    votes_all = np.bincount(pair, minlength=labels.max() + 1)
    keep_low = votes_low >= votes_all - votes_low
    flip = np.where(keep_low[pair], ~in_low, in_low)
    state.faces = np.where(flip[:, None], faces[:, ::-1], faces)
    state.record(
        "orientation",
        f"flipped {np.count_nonzero(flip)} faces to make the orientation consistent",
        np.count_nonzero(flip),
    )


def _boundary_loops(faces: np.ndarray) -> tuple[list[np.ndarray], int]:
    """Ordered boundary loops (as traversed by their faces) and how many were ambiguous."""
    _, counts, half_edge_to_edge = edge_table(faces)
    flat_edge = half_edge_to_edge.reshape(-1)
    boundary = (flat_edge >= 0) & (counts[np.maximum(flat_edge, 0)] == 1)
    starts = faces.reshape(-1)[boundary]
    ends = faces[:, [1, 2, 0]].reshape(-1)[boundary]
    unique_starts, n_out = np.unique(starts, return_counts=True)
    ambiguous = set(unique_starts[n_out > 1].tolist())
    successor = dict(zip(starts.tolist(), ends.tolist(), strict=True))
    loops, n_ambiguous, visited = [], 0, set()
    for start in starts.tolist():
        if start in visited:
            continue
        loop, vertex, ok = [], start, True
        while vertex not in visited:
            visited.add(vertex)
            loop.append(vertex)
            ok = ok and vertex not in ambiguous and vertex in successor
            vertex = successor.get(vertex, start)
        if ok and vertex == start and len(loop) >= 3:
            loops.append(np.asarray(loop, dtype=np.int64))
        else:
            n_ambiguous += 1
    return loops, n_ambiguous


def _fill_holes(state: _State, max_hole_edges: int) -> None:
    """Close each small boundary loop with a fan around a new centre vertex."""
    loops, n_ambiguous = _boundary_loops(state.faces)
    new_faces, new_vertices, n_filled, n_left = [], [], 0, n_ambiguous
    next_index = len(state.vertices)
    for loop in loops:
        if len(loop) > max_hole_edges:
            n_left += 1
            continue
        following = np.roll(loop, -1)
        if len(loop) == 3:
            triangle = loop[[0, 2, 1]][None, :]
            if degenerate_face_mask(state.vertices, triangle)[0]:
                n_left += 1
                continue
            new_faces.append(triangle)
        else:
            centre = np.full(len(loop), next_index, dtype=np.int64)
            new_faces.append(np.stack([following, loop, centre], axis=1))
            new_vertices.append(state.vertices[loop].mean(axis=0))
            next_index += 1
        n_filled += 1
    if n_filled:
        state.faces = np.concatenate([state.faces, *new_faces])
        if new_vertices:
            state.vertices = np.concatenate([state.vertices, np.asarray(new_vertices)])
            state.vertex_map = np.concatenate(
                [state.vertex_map, np.full(len(new_vertices), -1, dtype=np.int64)]
            )
        state.record(
            "holes",
            f"filled {n_filled} boundary loops of at most {max_hole_edges} edges "
            f"({len(new_vertices)} centre vertices added)",
            n_filled,
        )
    if n_left:
        state.record(
            "holes",
            f"left {n_left} boundary loops open (longer than {max_hole_edges} edges or "
            "touching another loop)",
            0,
            level=logging.WARNING,
        )


def _orient_outward(state: _State) -> None:
    """Flip closed components whose signed volume is negative, so normals point outward."""
    _, labels = face_components(state.faces, len(state.vertices))
    corners = state.vertices[state.faces]
    signed = np.einsum("fi,fi->f", corners[:, 0], np.cross(corners[:, 1], corners[:, 2]))
    volumes = np.bincount(labels, weights=signed)
    inward = volumes < 0
    if np.any(inward):
        flip = inward[labels]
        state.faces = np.where(flip[:, None], state.faces[:, ::-1], state.faces)
        state.record(
            "outward_normals",
            f"reversed {np.count_nonzero(inward)} closed components whose normals pointed inward",
            np.count_nonzero(inward),
        )


def _run_pymeshfix(state: _State) -> None:
    try:
        import pymeshfix
    except ImportError as error:
        raise state.fail("--repair-manifold needs pymeshfix; install morphvq[repair]") from error
    from scipy.spatial import cKDTree

    vertices, faces = pymeshfix.clean_from_arrays(state.vertices, state.faces)
    vertices = np.asarray(vertices, dtype=np.float64)
    distance, nearest = cKDTree(state.vertices).query(vertices)
    state.vertex_map = np.where(distance == 0.0, state.vertex_map[nearest], -1)
    n_changed = int(np.count_nonzero(distance != 0.0)) + abs(len(faces) - len(state.faces))
    state.vertices, state.faces = vertices, np.asarray(faces, dtype=np.int64)
    state.record("pymeshfix", "rebuilt a closed manifold surface with pymeshfix (GPL)", n_changed)


def repair_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    drop_fragments: bool = True,
    min_component_fraction: float = 0.05,
    fill_holes: bool = True,
    max_hole_edges: int = 100,
    use_pymeshfix: bool = False,
    source: str | None = None,
) -> RepairResult:
    """Remove the defects that break operators and topology, recording each change.

    Steps, each applied only when needed: drop NaN/inf vertices and their faces, degenerate and
    duplicate faces; keep two faces on every edge used by three or more; split pinched
    (non-manifold) vertices; drop unreferenced vertices; drop small fragments (never a large
    piece); make face orientation consistent; fill boundary loops of at most
    ``max_hole_edges`` edges; reverse inward-facing closed components; optionally rebuild with
    pymeshfix (GPL, ``morphvq[repair]``), which the default path does not need.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    drop_fragments : bool
        Discard pieces holding less than ``min_component_fraction`` of the area (the largest
        piece is always kept; several large pieces are kept with a warning).
    min_component_fraction : float
        Area share under which a separate piece counts as a fragment.
    fill_holes : bool
        Close small holes; filled loops of more than 3 edges gain one centre vertex each.
    max_hole_edges : int
        Longer boundary loops are left open (an open scan is not a hole).
    use_pymeshfix : bool
        Rebuild a mesh that is still non-manifold or open with pymeshfix (``morphvq[repair]``).
    source : str, optional
        File name used in log lines and errors.

    Returns
    -------
    RepairResult

    Raises
    ------
    MeshError
        One line naming ``source``: when the arrays are malformed (see
        :func:`~morphvq.io.mesh_arrays.validate_mesh_arrays`; NaN/inf coordinates and
        repeated-index faces are accepted, they are what this removes), or when fewer than 4
        vertices or no faces remain.

    Examples
    --------
    >>> import numpy as np, trimesh
    >>> box = trimesh.creation.box()
    >>> result = repair_mesh(box.vertices, np.vstack([box.faces, box.faces[:1]]))
    >>> [repair.step for repair in result.repairs], len(result.faces)
    (['duplicate_faces'], 12)
    """
    where = str(source) if source is not None else "mesh"
    # NaN/inf vertices and repeated-index faces are what the steps below remove.
    vertices, faces = validate_mesh_arrays(
        vertices, faces, where, allow_nonfinite=True, allow_repeated=True
    )
    state = _State(vertices.copy(), faces.copy(), where)

    _drop_bad_elements(state)
    if len(state.faces):
        _resolve_non_manifold_edges(state)
        _split_non_manifold_vertices(state)
    n_unused = state.compact()
    if n_unused:
        state.record("unreferenced_vertices", f"removed {n_unused} unreferenced vertices", n_unused)
    if len(state.faces) == 0 or len(state.vertices) < 4:
        raise state.fail(
            f"nothing usable left ({len(state.vertices)} vertices, {len(state.faces)} faces "
            "after removing bad elements); re-export or re-segment the mesh"
        )
    if drop_fragments:
        _drop_small_components(state, min_component_fraction)
        state.compact()
    _orient_consistently(state)
    report = check_mesh(state.vertices, state.faces)
    if fill_holes and report.n_boundary_loops:
        _fill_holes(state, max_hole_edges)
        report = check_mesh(state.vertices, state.faces)
        if report.n_non_manifold_vertices:  # a filled hole can pinch where two loops touched
            _split_non_manifold_vertices(state)
            report = check_mesh(state.vertices, state.faces)
    if use_pymeshfix and not (report.is_manifold and report.is_closed):
        _run_pymeshfix(state)
        report = check_mesh(state.vertices, state.faces)
        if not report.is_manifold:
            raise state.fail("still non-manifold after pymeshfix; re-segment the mesh")
    if report.is_closed and report.is_manifold and report.is_oriented:
        _orient_outward(state)
    if len(state.faces) == 0 or len(state.vertices) < 4:
        raise state.fail("nothing usable left after repair; re-export or re-segment the mesh")
    vertex_map = state.vertex_map.copy()
    return RepairResult(
        vertices=state.vertices,
        faces=state.faces,
        repairs=tuple(state.repairs),
        vertex_map=vertex_map,
    )


def prepare_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    target_vertices: int | None = None,
    drop_fragments: bool = True,
    min_component_fraction: float = 0.05,
    fill_holes: bool = True,
    max_hole_edges: int = 100,
    use_pymeshfix: bool = False,
    source: str | None = None,
) -> PreparedMesh:
    """Check, repair and optionally decimate one mesh: the whole of ``morphvq prepare``.

    Parameters
    ----------
    vertices : (n_vertices, 3) float64
    faces : (n_faces, 3) int64
    target_vertices : int, optional
        Decimate to about this many vertices after repair; None keeps the resolution.
    drop_fragments, fill_holes, max_hole_edges, use_pymeshfix, source
        As in :func:`repair_mesh`.

    Returns
    -------
    PreparedMesh

    Raises
    ------
    MeshError
        One line naming ``source`` when the mesh cannot be made usable.
    """
    vertices, faces = validate_mesh_arrays(
        vertices, faces, source, allow_nonfinite=True, allow_repeated=True
    )
    report_before = check_mesh(vertices, faces, source)
    options = dict(
        drop_fragments=drop_fragments,
        min_component_fraction=min_component_fraction,
        fill_holes=fill_holes,
        max_hole_edges=max_hole_edges,
        source=source,
    )
    result = repair_mesh(vertices, faces, use_pymeshfix=use_pymeshfix, **options)
    new_vertices, new_faces, vertex_map = result.vertices, result.faces, result.vertex_map
    repairs = result.repairs
    full_vertices = full_faces = None
    if target_vertices is not None and len(new_vertices) > target_vertices:
        try:
            decimated = decimate_to_vertices(new_vertices, new_faces, target_vertices, check=False)
        except MeshError as error:
            raise MeshError(f"{source or 'mesh'}: {error}") from error
        repairs = repairs + (
            Repair(
                "decimate",
                f"decimated {len(result.vertices)} -> {len(decimated[0])} vertices",
                len(result.vertices) - len(decimated[0]),
            ),
        )
        logger.info("%s: %s", source or "mesh", repairs[-1].reason)
        # Edge collapse can pinch thin walls into non-manifold edges or vertices and leave
        # slivers; the same repair as above makes the decimated surface valid again.
        again = repair_mesh(*decimated, use_pymeshfix=False, **options)
        repairs = repairs + tuple(
            Repair(f"after_decimate_{r.step}", r.reason, r.count) for r in again.repairs
        )
        new_vertices, new_faces, vertex_map = again.vertices, again.faces, None
        full_vertices, full_faces = result.vertices, result.faces
        after = check_mesh(new_vertices, new_faces)
        if not after.is_manifold:
            raise MeshError(
                f"{source or 'mesh'}: decimating to {target_vertices} vertices left a "
                "non-manifold surface even after repair; choose a larger --vertices"
            )
    return PreparedMesh(
        vertices=new_vertices,
        faces=new_faces,
        report_before=report_before,
        report_after=check_mesh(new_vertices, new_faces),
        repairs=repairs,
        vertex_map=vertex_map,
        full_vertices=full_vertices,
        full_faces=full_faces,
    )
