#!/usr/bin/env python3
"""Fits the pose prior (the paper's L_gmm, SMPLify's Gaussian mixture) on retargeted CMU mocap.

Input: the poses written by `body/examples/retarget_cmu.rs` (`<poses>.f32`: frames x 69 float32,
the 23 fitted bones' axis-angle rotations in `BodyModel::body_bones()` order; `<poses>.json`: the
sequences they came from). Output: `models/prior/pose_gmm.safetensors` (see `docs/prior.md`).

    tools/.venv-prior/bin/python tools/fit_pose_prior.py --poses target/prior/poses \
        --out models/prior/pose_gmm.safetensors

The `test` split of the CMU expmap set is held out (not fitted); the script prints the mean
log-likelihood of the training and held-out poses and the energy (`docs/prior.md`) of the rest
pose, of held-out poses and of implausible poses.
"""
import argparse
import collections
import json
import math
import sys

import numpy as np
import sklearn
from safetensors.numpy import save_file
from sklearn.mixture import GaussianMixture

FORMAT = "troupe-pose-gmm"
FORMAT_VERSION = 1
ACKNOWLEDGEMENT = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)


def energies(x, weights, means, prec_chol):
    """Per pose: min over k of 0.5 |U_k^T (x - mu_k)|^2 + c_k (see docs/prior.md), and the k."""
    logdet = 2.0 * np.log(np.abs(np.diagonal(prec_chol, axis1=1, axis2=2))).sum(1)
    c = -np.log(weights) - 0.5 * logdet
    c = c - c.min()
    e = np.empty((x.shape[0], len(weights)))
    for k in range(len(weights)):
        y = (x - means[k]) @ prec_chol[k]
        e[:, k] = 0.5 * (y * y).sum(1) + c[k]
    return e.min(1), e.argmin(1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--poses", default="target/prior/poses")
    ap.add_argument("--out", default="models/prior/pose_gmm.safetensors")
    ap.add_argument("--components", type=int, default=8)
    ap.add_argument("--reg-covar", type=float, default=0.01,
                    help="added to every component's covariance diagonal (rad^2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--command", default=None,
                    help="the full producing command, recorded in the file's metadata")
    a = ap.parse_args()

    meta = json.load(open(a.poses + ".json"))
    bones = meta["bones"]
    dim = 3 * len(bones)
    x = np.fromfile(a.poses + ".f32", dtype="<f4").reshape(-1, dim).astype(np.float64)
    if x.shape[0] != meta["rows"]:
        sys.exit(f"{a.poses}.f32 has {x.shape[0]} poses, {a.poses}.json says {meta['rows']}")
    held = np.zeros(x.shape[0], dtype=bool)
    counts = collections.OrderedDict()
    for s in meta["sequences"]:
        rows = slice(s["first_row"], s["first_row"] + s["frames"])
        is_test = s["set"] == "cmu_expmap" and s["split"] == "test"
        held[rows] = is_test
        key = (s["set"], "test" if is_test else "train", s["action"])
        n, f = counts.get(key, (0, 0))
        counts[key] = (n + 1, f + s["frames"])
    train, test = x[~held], x[held]
    print(f"{x.shape[0]} poses: {train.shape[0]} train, {test.shape[0]} held out", file=sys.stderr)

    gmm = GaussianMixture(
        n_components=a.components,
        covariance_type="full",
        reg_covar=a.reg_covar,
        max_iter=500,
        n_init=2,
        random_state=a.seed,
    )
    gmm.fit(train)
    ll_train = float(gmm.score(train))
    ll_test = float(gmm.score(test))
    print(f"converged {gmm.converged_} after {gmm.n_iter_} iterations", file=sys.stderr)
    print(f"mean log-likelihood: train {ll_train:.2f}, held out {ll_test:.2f}", file=sys.stderr)

    w = gmm.weights_.astype(np.float32)
    mu = gmm.means_.astype(np.float32)
    u = gmm.precisions_cholesky_.astype(np.float32)
    w64, mu64, u64 = (v.astype(np.float64) for v in (w, mu, u))

    # Energies (float32-rounded parameters, as the Rust code reads them).
    e_train, _ = energies(train, w64, mu64, u64)
    e_test, _ = energies(test, w64, mu64, u64)
    rest = np.zeros((1, dim))
    e_rest = float(energies(rest, w64, mu64, u64)[0][0])
    rng = np.random.default_rng(a.seed)
    knee = [bones.index(b) for b in ("lowerleg01.L", "lowerleg01.R")]
    # The knee's flexion sign in the data: the mean of its x component (flexion axis).
    flex = np.sign(train[:, 3 * knee[0]].mean())
    backwards = np.zeros((1, dim))
    backwards[0, 3 * knee[0]] = -flex * math.pi / 2
    forwards = np.zeros((1, dim))
    forwards[0, 3 * knee[0]] = flex * math.pi / 2
    uniform = rng.uniform(-math.pi / 2, math.pi / 2, size=(1000, dim))
    e_back = float(energies(backwards, w64, mu64, u64)[0][0])
    e_fwd = float(energies(forwards, w64, mu64, u64)[0][0])
    e_uni, _ = energies(uniform, w64, mu64, u64)
    q = lambda v: {p: float(np.percentile(v, p)) for p in (5, 50, 95)}  # noqa: E731
    report = {
        "mean_log_likelihood_train": ll_train,
        "mean_log_likelihood_held_out": ll_test,
        "energy_rest_pose": e_rest,
        "energy_train_percentiles": q(e_train),
        "energy_held_out_percentiles": q(e_test),
        "energy_left_knee_flexed_90deg": e_fwd,
        "energy_left_knee_bent_backwards_90deg": e_back,
        "energy_uniform_angles_pm90deg_percentiles": q(e_uni),
    }
    print(json.dumps(report, indent=1), file=sys.stderr)

    fitted_on = {
        "datasets": {
            "cmu_expmap": "CMU mocap as 38-joint exponential maps (chaneyddtt/Convolutional-Sequence-to-"
            "Sequence-Model-for-Human-Dynamics, data/cmu_mocap, commit f27ccb4e), 120 fps, every 4th frame",
            "cmu_bvh": "CMU subjects 1, 2, 3, 5, 6, 7 retargeted to a CC_Base rig (DragonForgedTheArtist/IClone-"
            "CMU-Mocap, All_BVH, commit 79529f96), 60 fps, every 2nd frame, frame 0 (T-pose) dropped",
        },
        "retargeting": "body/examples/retarget_cmu.rs onto " + meta["model"],
        "train_poses": int(train.shape[0]),
        "held_out_poses": int(test.shape[0]),
        "held_out": "the test split of cmu_expmap",
        "sequences": [
            {"set": k[0], "split": k[1], "action": k[2], "sequences": n, "poses": f}
            for k, (n, f) in counts.items()
        ],
    }
    metadata = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "bones": json.dumps(bones),
        "dim": str(dim),
        "components": str(a.components),
        "energy": "min_k 0.5 |U_k^T (x - mu_k)|^2 + c_k, c_k = -log w_k - 0.5 log det(U_k U_k^T) - "
        "min_j(-log w_j - 0.5 log det(U_j U_j^T)); x = body_pose flattened (radians, axis-angle)",
        "fit": json.dumps({
            "library": f"scikit-learn {sklearn.__version__} GaussianMixture",
            "covariance_type": "full",
            "reg_covar": a.reg_covar,
            "n_init": 2,
            "max_iter": 500,
            "random_state": a.seed,
            "converged": bool(gmm.converged_),
        }),
        "fitted_on": json.dumps(fitted_on),
        "report": json.dumps(report),
        "command": a.command or " ".join(sys.argv),
        "acknowledgement": ACKNOWLEDGEMENT,
        "terms": "CMU Graphics Lab Motion Capture Database: free for research; may be included in "
        "commercially-sold products but not resold directly, even in converted form.",
    }
    save_file(
        {"weights": w, "means": mu, "precision_cholesky": u},
        a.out,
        metadata=metadata,
    )
    print(f"wrote {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
