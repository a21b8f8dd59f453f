#!/usr/bin/env python3
"""Draws retargeted poses next to the mocap they came from, for checking the retargeting by eye.

Reads `<out>_views.json` written by `body/examples/retarget_cmu.rs --views N` and writes a PNG:
per view a front (X = the body's left to the right, Z up) and a side view (Y: the front, -Y, to
the left): the mocap stick figure (thick grey) under the fitted body model's joints (thin; red
where X > 3 cm, blue where X < -3 cm), both in the mocap's orientation (the fitted root rotation
kept), centred at the root, the mocap scaled to the body's size.

    tools/.venv-body/bin/python tools/fit_pose_prior_view.py target/prior/poses_views.json out.png
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def rodrigues(v):
    a = np.linalg.norm(v)
    if a < 1e-12:
        return np.eye(3)
    k = v / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def draw(ax, pts, parents, axes, colour, names=None):
    for i, p in enumerate(parents):
        if p < 0:
            continue
        c = colour
        if names is not None:
            n = names[i]
            c = "tab:red" if n == "L" else ("tab:blue" if n == "R" else colour)
        ax.plot([pts[i, axes[0]], pts[p, axes[0]]], [pts[i, axes[1]], pts[p, axes[1]]], color=c, lw=2)


def side_of(pts):
    # Left/right by the sign of X in the pelvis-aligned frame: only for colouring.
    return ["L" if x > 0.02 else ("R" if x < -0.02 else "M") for x in pts[:, 0]]


def mesh(ax, vertices, faces):
    """Front view (looking along +Y) of a mesh, painter's algorithm, Lambert shading."""
    from matplotlib.collections import PolyCollection

    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    # The camera is at -Y looking at +Y: faces whose normal has y < 0 face it.
    shade = np.clip(-normal[:, 1], 0, 1) * 0.8 + 0.2
    order = np.argsort(-tri[:, :, 1].mean(1))  # far (large y) first
    polys = tri[order][:, :, [0, 2]]
    colours = np.repeat(shade[order, None], 3, axis=1) * np.array([0.9, 0.75, 0.6])
    ax.add_collection(PolyCollection(polys, facecolors=colours, edgecolors="none"))
    ax.set_aspect("equal")
    ax.set_xlim(-1.0, 1.0)
    ax.set_ylim(-1.1, 0.9)
    ax.tick_params(labelsize=5)


def main():
    views = json.load(open(sys.argv[1]))
    out = sys.argv[2]
    n = len(views)
    cols = 2
    rows = (n + cols - 1) // cols
    fig, axs = plt.subplots(rows, 3 * cols, figsize=(6 * cols, 3.4 * rows))
    axs = np.atleast_2d(axs)
    for ax in axs.flat:
        ax.axis("off")
    for r, v in enumerate(views):
        m = np.array(v["mocap"], dtype=float)
        mp = v["mocap_parents"]
        b = np.array(v["body_joints"], dtype=float)
        bp = v["body_parents"]
        # Both centred at their roots; the mocap scaled to the body's size (RMS distance of the
        # joints to the root).
        m = m - m[0]
        b = b - b[0]
        m = m * np.sqrt((b**2).sum(1).mean() / max((m**2).sum(1).mean(), 1e-12))
        for c, (axes, title) in enumerate([((0, 2), "front"), ((1, 2), "side")]):
            ax = axs[r // cols, 3 * (r % cols) + c]
            ax.axis("on")
            for i, p in enumerate(mp):
                if p >= 0:
                    ax.plot(m[[i, p], axes[0]], m[[i, p], axes[1]], color="0.6", lw=5, alpha=0.6)
            for i, p in enumerate(bp):
                if p >= 0:
                    colour = "tab:red" if b[i, 0] > 0.03 else ("tab:blue" if b[i, 0] < -0.03 else "k")
                    ax.plot(b[[i, p], axes[0]], b[[i, p], axes[1]], color=colour, lw=1.5)
            ax.set_aspect("equal")
            ax.set_xlim(-1.0, 1.0)
            ax.set_ylim(-1.1, 0.9)
            ax.tick_params(labelsize=5)
            name = v["file"].split("/")[-1].replace(".txt.gz", "").replace(".bvh.gz", "")
            ax.set_title(f"{name} f{v['frame']} {title}\n{v['mean_direction_error_deg']:.1f} deg", fontsize=7)
        if "vertices" in v:
            ax = axs[r // cols, 3 * (r % cols) + 2]
            ax.axis("on")
            mesh(ax, np.array(v["vertices"], dtype=float) - np.array(v["body_joints"][0]), np.array(v["faces"]))
            ax.set_title("body mesh, front", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)


if __name__ == "__main__":
    main()
