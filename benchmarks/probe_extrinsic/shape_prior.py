"""Does a shape model of the templates' own landmarks pull the estimates towards the truth?

    python shape_prior.py [../cache/skull/default/morphvq_auto]

For each skull (leave-one-out: the model is built from the other 20 experts' configurations),
the estimated configuration is aligned (similarity) to the templates' Procrustes mean, and
its deviation from the mean is shrunk: along each principal component j by
(l_j + tau2) / (l_j + tau2 + sigma2), outside their span by tau2 / (tau2 + sigma2), the
posterior mean of a Gaussian shape prior (covariance B L B' + tau2 I) observed with isotropic
noise sigma2. Prints the truth's share outside the span, the error's, and ALPACA's figure
over a grid of (tau2, sigma2).
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _workdirs import CACHE

from morphvq.io.landmarks import read_landmarks

TRUTH = Path(__file__).resolve().parents[3] / "shared" / "data" / "mouse_skull" / "landmarks"
RUN = Path(sys.argv[1]) if len(sys.argv) > 1 else CACHE / "skull" / "default" / "morphvq_auto"


def similarity(a, b):
    """s, R, ca, cb with b ~ s (a - ca) R + cb."""
    ca, cb = a.mean(0), b.mean(0)
    u, sv, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    return (sv * np.diag(d)).sum() / ((a - ca) ** 2).sum(), r, ca, cb


def gpa(configs, rounds=10):
    mean = configs[0] - configs[0].mean(0)
    for _ in range(rounds):
        aligned = []
        for c in configs:
            s, r, ca, cb = similarity(c, mean)
            aligned.append(s * (c - ca) @ r + cb)
        aligned = np.stack(aligned)
        new = aligned.mean(0)
        new -= new.mean(0)
        new *= np.sqrt((mean**2).sum() / (new**2).sum())
        mean = new
    return mean, aligned


def to_model(x, frame):
    s, r, ca, cb = frame
    return s * (x - ca) @ r + cb


def from_model(y, frame):
    s, r, ca, cb = frame
    return (y - cb) @ r.T / s + ca


def alpaca(p, t):
    return float(np.sqrt(np.mean(np.sum((p - t) ** 2, -1))))


def main():
    ids = sorted(p.name.split(".")[0] for p in (RUN / "mrk").glob("*.mrk.json"))
    truth = np.stack([read_landmarks(TRUTH / f"{s}.mrk.json").points for s in ids])
    pred = np.stack([read_landmarks(RUN / "mrk" / f"{s}.mrk.json").points for s in ids])
    n, L, _ = truth.shape
    grid_tau = (0.0, 0.001, 0.002, 0.004, 0.008, 0.016)
    grid_sigma = (0.0, 0.002, 0.004, 0.008, 0.016)
    figs = {(a, b): [] for a in grid_tau for b in grid_sigma}
    out_truth, out_err, in_err = [], [], []
    for t in range(n):
        others = [i for i in range(n) if i != t]
        mean, aligned = gpa(truth[others])
        dev = (aligned - mean).reshape(len(others), -1)
        _, sv, vt = np.linalg.svd(dev, full_matrices=False)
        lam = sv**2 / (len(others) - 1)
        keep = lam > 1e-12
        basis, lam = vt[keep], lam[keep]
        s, r, ca, cb = similarity(pred[t], mean)
        frame = (s, r, ca, cb)
        d = (to_model(pred[t], frame) - mean).ravel()
        e = (to_model(pred[t], frame) - to_model(truth[t], frame)).ravel()
        dt = (to_model(truth[t], frame) - mean).ravel()
        out_truth.append(np.sum((dt - basis.T @ (basis @ dt)) ** 2) / L / s**2)
        out_err.append(np.sum((e - basis.T @ (basis @ e)) ** 2) / L / s**2)
        in_err.append(np.sum((basis @ e) ** 2) / L / s**2)
        coef = basis @ d
        rest = d - basis.T @ coef
        for tau in grid_tau:
            for sigma in grid_sigma:
                tau_m, sigma_m = tau * s**2, sigma * s**2  # mm^2 -> model units
                shrunk = basis.T @ (coef * (lam + tau_m) / (lam + tau_m + sigma_m))
                if tau_m + sigma_m > 0:
                    shrunk = shrunk + rest * tau_m / (tau_m + sigma_m)
                else:
                    shrunk = shrunk + rest
                est = from_model(mean + shrunk.reshape(L, 3), frame)
                figs[tau, sigma].append(alpaca(est, truth[t]))
    print(
        f"{n} skulls; per-landmark mean squared (mm^2): truth outside the others' span "
        f"{np.mean(out_truth):.4f}, error outside {np.mean(out_err):.4f}, inside {np.mean(in_err):.4f}"
    )
    print("as estimated:", f"{np.mean([alpaca(pred[t], truth[t]) for t in range(n)]):.4f}")
    print("tau2 \\ sigma2 " + " ".join(f"{b:7.3f}" for b in grid_sigma))
    for a in grid_tau:
        print(f"{a:13.3f} " + " ".join(f"{np.mean(figs[a, b]):7.4f}" for b in grid_sigma))


if __name__ == "__main__":
    main()
