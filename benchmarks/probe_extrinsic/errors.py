"""Where the skull error sits, from a landmark output folder (offline, no registration).

    python errors.py [../cache/skull/default/morphvq_auto]

Prints: how much of the squared error is a bias shared by all specimens (in a Procrustes
frame) and what subtracting it (leave-one-out) gives; the share along the surface normal;
the combined error against the single templates' (errors common to all templates cannot be
averaged away); mirrored partner estimates mixed in; and how the per-landmark error follows
the experts' own left/right disagreement.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _workdirs import CACHE

from morphvq.evaluation.symmetry import bilateral_partners
from morphvq.io.landmarks import read_landmarks
from morphvq.matching.surface import MeshSurface
from morphvq.matching.symmetry import rigid_fit
from morphvq.workflow.workdir import WorkDir

TRUTH = Path(__file__).resolve().parents[3] / "shared" / "data" / "mouse_skull" / "landmarks"
RUN = Path(sys.argv[1]) if len(sys.argv) > 1 else CACHE / "skull" / "default" / "morphvq_auto"
FLIP = np.array([1.0, -1.0, 1.0])


def alpaca(p, t):
    return float(np.mean(np.sqrt(np.mean(np.sum((p - t) ** 2, -1), -1))))


def procrustes(a, b):
    """Rotation, scale, centres taking configuration a onto b."""
    ma, mb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((a - ma).T @ (b - mb))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ d @ vt, (s * np.diag(d)).sum() / ((a - ma) ** 2).sum(), ma, mb


def main():
    stored = np.load(RUN / "estimates.npz")
    ids = [str(s) for s in stored["targets"]]
    estimates = stored["estimates"].astype(float)
    truth = np.stack([read_landmarks(TRUTH / f"{s}.mrk.json").points for s in ids])
    pred = np.stack([read_landmarks(RUN / "mrk" / f"{s}.mrk.json").points for s in ids])
    partner = bilateral_partners(list(truth))
    print(f"ALPACA figure {alpaca(pred, truth):.4f} mm ({len(ids)} skulls)")

    # 1. Bias shared by all specimens, in the frame of the mean predicted configuration.
    mean = pred[0].copy()
    for _ in range(5):
        aligned = []
        for p in pred:
            r, s, ma, mb = procrustes(p, mean)
            aligned.append(s * (p - ma) @ r + mb)
        mean = np.mean(aligned, 0)
    rotations = [procrustes(p, mean)[0] for p in pred]
    error = np.stack([(t - p) @ r for p, t, r in zip(pred, truth, rotations, strict=True)])
    squared = np.sum(error**2, -1)
    bias = error.mean(0)
    print(f"shared bias: {np.sum(bias**2, -1).mean() / squared.mean():.1%} of the squared error")
    for shrink in (1.0, 0.5):
        corrected = np.stack(
            [
                pred[i] + shrink * np.delete(error, i, 0).mean(0) @ rotations[i].T
                for i in range(len(ids))
            ]
        )
        print(f"  minus {shrink:g} x the others' mean error: {alpaca(corrected, truth):.4f} mm")

    # 2. Along the surface normal or along the surface.
    work = WorkDir(CACHE / "work_skull12000").load()
    normal_sq = []
    for i, sid in enumerate(ids):
        mesh = work.mesh(sid)
        surface = MeshSurface(mesh.vertices, mesh.faces)
        _, where, _ = surface.project(pred[i])
        normal_sq.append(
            np.einsum("ld,ld->l", truth[i] - pred[i], surface.face_normals(where.face)) ** 2
        )
    print(
        f"along the normal: {np.sum(normal_sq) / np.sum((truth - pred) ** 2):.1%} of the squared error"
    )

    # 3. Combined against single templates.
    used = np.isfinite(estimates[..., 0, 0])
    single = np.nanmean(np.sum((estimates - truth[:, None]) ** 2, -1), axis=(1, 2))
    combined = np.mean(np.sum((pred - truth) ** 2, -1), -1)
    print(
        f"mean squared error: combined {combined.mean():.4f} mm^2, single used templates "
        f"{single.mean():.4f} mm^2 ({int(used.sum(1).mean())} per target)"
    )

    # 4. Mirrored partner estimates mixed in (weight 0.25), and the experts' asymmetry.
    mixed = []
    for i in range(len(ids)):
        e = estimates[i][used[i]]
        centre = np.median(e, 0)
        mirrored = (centre * FLIP)[partner]
        r, t = rigid_fit(mirrored, centre)
        mixed.append(0.75 * centre + 0.25 * np.median((e * FLIP)[:, partner] @ r + t, 0))
    print(f"mirrored partners mixed in at 0.25: {alpaca(np.stack(mixed), truth):.4f} mm")
    asymmetry = []
    for t_ in truth:
        mirrored = (t_ * FLIP)[partner]
        r, t = rigid_fit(mirrored, t_)
        asymmetry.append(np.linalg.norm(mirrored @ r + t - t_, axis=1))
    asymmetry = np.sqrt(np.mean(np.square(asymmetry), 0))
    per_landmark = np.sqrt(np.mean(np.sum((pred - truth) ** 2, -1), 0))
    print(
        "per-landmark error vs the experts' left/right disagreement (landmark against its "
        f"mirrored partner): correlation {np.corrcoef(per_landmark, asymmetry)[0, 1]:.2f}"
    )
    for l in np.argsort(-per_landmark)[:6]:
        print(
            f"  landmark {l + 1} (partner {partner[l] + 1}): error {per_landmark[l]:.3f} mm, "
            f"disagreement {asymmetry[l]:.3f} mm"
        )


if __name__ == "__main__":
    main()
