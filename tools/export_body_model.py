#!/usr/bin/env python3
"""Export the Anny body model (PyPI `anny==0.6.2`) to safetensors files that the Rust crate
`troupe-body` loads without Python, together with our 75 contact regions and test fixtures.

Run from the repository root:

    python3 tools/export_body_model.py

The script creates its own virtual environment (`tools/.venv-body`, from
`tools/requirements-body.txt`) on first use and re-runs itself inside it. Anny's model cache and
Warp's kernel cache are kept under that venv. Outputs (paths relative to the repository root):

    models/body/anny_notoes.safetensors               12,272 vertices, watertight
    models/body/anny_notoes_collapse10pc.safetensors  1,229 vertices
    body/tests/fixtures/anny_notoes_fixtures.safetensors
    body/tests/fixtures/anny_notoes_collapse10pc_fixtures.safetensors

See tools/README.md ("Body model export") and docs/body.md for the file format.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VENV = REPO / "tools" / ".venv-body"
REQUIREMENTS = REPO / "tools" / "requirements-body.txt"

FORMAT_NAME = "troupe-body-model"
FORMAT_VERSION = 1
ANNY_VERSION = "0.6.2"
RIG = "anny-notoes"
TOPOLOGIES = ["notoes", "notoes_collapse10pc"]
# The reference topology whose keypoint regressor Anny ships (weights over the MakeHuman base mesh).
KEYPOINT_SOURCE_TOPOLOGY = "anny"

# The fitting parameterisation: the root carries the global rotation and translation; these 23
# body bones are free during fitting; every other bone (fingers, eyes, twist bones) stays at rest.
FITTED_BONES = [
    "root",
    "spine05", "spine04", "spine03", "spine02", "spine01",
    "neck01", "head",
    "clavicle.L", "clavicle.R",
    "upperarm01.L", "upperarm01.R",
    "lowerarm01.L", "lowerarm01.R",
    "wrist.L", "wrist.R",
    "upperleg01.L", "upperleg01.R",
    "lowerleg01.L", "lowerleg01.R",
    "foot.L", "foot.R",
    "shoulder01.L", "shoulder01.R",
]  # fmt: skip

# 17 body parts by dominant bone. Central parts first, then the sided ones (".L" is +X, the body's left).
CENTRAL_PARTS = {
    # part: (bones, midline regions, lateral region pairs)
    "head": (["head", "eye.L", "eye.R"], 2, 2),
    "neck": (["neck01", "neck02", "neck03"], 2, 0),
    "chest": (["spine01", "spine02", "clavicle.L", "clavicle.R"], 2, 4),
    "abdomen": (["spine03", "spine04"], 2, 2),
    "pelvis": (["root", "spine05", "pelvis.L", "pelvis.R"], 1, 3),
}
SIDED_PARTS = {
    # part: (bone prefixes, regions per side)
    "upperarm": (["shoulder01", "upperarm01", "upperarm02"], 4),
    "forearm": (["lowerarm01", "lowerarm02"], 4),
    "hand": (["wrist", "finger", "metacarpal"], 4),
    "thigh": (["upperleg01", "upperleg02"], 4),
    "shin": (["lowerleg01", "lowerleg02"], 3),
    "foot": (["foot"], 3),
}
N_REGIONS = 75

LICENCES = {
    "code": "Anny (c) 2025 NAVER Corp., Apache License 2.0 (https://github.com/naver/anny)",
    "assets": "MakeHuman / MPFB2 assets as packaged in anny: CC0 1.0 Universal",
    "export": "Troupe export and contact regions: Apache License 2.0",
}


# ----------------------------------------------------------------------------------------------
# Virtual environment
# ----------------------------------------------------------------------------------------------
def ensure_venv() -> None:
    """Re-run this script inside tools/.venv-body, creating it first when missing."""
    if Path(sys.prefix).resolve() == VENV.resolve():
        return
    python = VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {VENV.relative_to(REPO)} ...", flush=True)
        subprocess.check_call([sys.executable, "-m", "venv", str(VENV)])
        subprocess.check_call([str(python), "-m", "pip", "install", "-r", str(REQUIREMENTS)])
    env = dict(os.environ)
    env.setdefault("ANNY_CACHE_DIR", str(VENV / "cache" / "anny"))
    env.setdefault("WARP_CACHE_PATH", str(VENV / "cache" / "warp"))
    os.execve(str(python), [str(python), str(Path(__file__).resolve()), *sys.argv[1:]], env)


# ----------------------------------------------------------------------------------------------
# Model building
# ----------------------------------------------------------------------------------------------
def build(topology: str):
    import anny

    model = anny.Anny(rig=RIG, topology=topology, skinning_method="lbs")
    model = model.to(dtype=__import__("torch").float64)
    assert model.pose_parameterization == "local-ref"
    assert model.bone_orientation == "cached"
    assert model.rest_orientation_refiner is None
    return model


def shape_mapping(model):
    """The phenotype -> target weight mapping restricted to the 6 free phenotypes.

    Anny's target k weight is the product over all 26 phenotype variations j with mask[k, j] of the
    interpolation coefficient of variation j. The 9 variations of the fixed phenotypes (cupsize,
    firmness, race, at their defaults) give a constant factor per target, which we fold into
    `shape_target_scale`; the 17 variations of the free phenotypes stay as a mask."""
    import torch
    from anny.models.model_data import PHENOTYPE_VARIATIONS
    from anny.models.phenotype import phenotype_blendshape_weights

    labels = list(model.phenotype_labels)
    assert labels == ["gender", "age", "muscle", "weight", "height", "proportions"], labels
    mask = model.stacked_phenotype_blend_shapes_mask.to(torch.float64)  # (624, 26)
    columns = [(group, name) for group, names in PHENOTYPE_VARIATIONS.items() for name in names]
    free_cols = []
    anchors = {}
    for label in labels:
        cols = [i for i, (group, _) in enumerate(columns) if group == label]
        free_cols.extend(cols)
        anchors[label] = model.anchors[label].to(torch.float64)
        assert len(cols) == len(anchors[label])
    fixed_cols = [i for i in range(len(columns)) if i not in free_cols]
    # The fixed factor: evaluate with the free variations masked out.
    fixed_mask = mask.clone()
    fixed_mask[:, free_cols] = 0.0
    default = torch.full((1, 6), 0.5, dtype=torch.float64)
    scale = phenotype_blendshape_weights(default, labels, model.anchors, fixed_mask, False)[0]
    free_mask = mask[:, free_cols]
    # One variation per phenotype at most in each target (the Rust derivative relies on it).
    offset = 0
    for label in labels:
        n = len(anchors[label])
        assert float(free_mask[:, offset : offset + n].sum(1).max()) <= 1.0
        offset += n
    del fixed_cols
    return free_mask, scale, anchors


def phenotype_to_coefficients(phenotypes, free_mask, scale, anchors, projection):
    """numpy re-implementation (checked against Anny) of the mapping the Rust crate uses."""
    import numpy as np

    phens = []
    for i, label in enumerate(["gender", "age", "muscle", "weight", "height", "proportions"]):
        a = anchors[label].numpy()
        value = float(np.clip(phenotypes[i], a[0], a[-1]))
        idx = int(np.searchsorted(a, value, side="left"))
        idx = min(max(idx, 1), len(a) - 1)
        alpha = (value - a[idx - 1]) / (a[idx] - a[idx - 1])
        w = np.zeros(len(a))
        w[idx - 1] = 1 - alpha
        w[idx] = alpha
        phens.append(w)
    phens = np.concatenate(phens)
    m = free_mask.numpy()
    weights = scale.numpy() * np.prod(phens[None] * m + (1 - m), axis=1)
    return weights @ projection


# ----------------------------------------------------------------------------------------------
# Keypoints: Anny's COCO regressor lives on the MakeHuman base mesh; transfer it to each topology
# ----------------------------------------------------------------------------------------------
def keypoint_regressor_on_source():
    import anny
    import torch
    from anny.keypoints import KeypointsRegressor

    source = build(KEYPOINT_SOURCE_TOPOLOGY)
    regressor = KeypointsRegressor.coco(source)
    weights = regressor.regression_weights.to(torch.float64)  # (23, V_source), dense
    return source, weights, list(regressor.labels)


def transfer_keypoints(source, source_weights, target):
    """Project every source vertex with a keypoint weight onto the target's rest surface (default
    shape) and spread its weight over the three corners of the closest triangle barycentrically."""
    import numpy as np
    import torch
    from anny.utils.warp_mesh_utils import point_to_mesh_distance_and_face_uvs

    source_rest = source()["rest_vertices"][0].detach()
    target_rest = target()["rest_vertices"][0].detach()
    faces = target.faces.to(torch.int64)
    used = torch.nonzero(source_weights.abs().sum(0) > 0)[:, 0]
    distances, face_ids, uvs = point_to_mesh_distance_and_face_uvs(
        points=source_rest[used].to(torch.float32),
        vertices=target_rest.to(torch.float32),
        faces=faces,
        max_dist=1.0,
    )
    uvs = uvs.to(torch.float64)
    bary = torch.stack([uvs[:, 0], uvs[:, 1], 1.0 - uvs[:, 0] - uvs[:, 1]], 1)
    corners = faces[face_ids]
    dense = torch.zeros((source_weights.shape[0], target_rest.shape[0]), dtype=torch.float64)
    for c in range(3):
        dense.index_add_(1, corners[:, c], source_weights[:, used] * bary[:, c][None])
    rows, cols, vals = [], [], []
    offsets = [0]
    for k in range(dense.shape[0]):
        nz = torch.nonzero(dense[k].abs() > 0)[:, 0]
        cols.append(nz.numpy())
        vals.append(dense[k, nz].numpy())
        offsets.append(offsets[-1] + len(nz))
    return (
        np.asarray(offsets, dtype=np.uint32),
        np.concatenate(cols).astype(np.uint32),
        np.concatenate(vals),
        float(distances.max()),
    )


# ----------------------------------------------------------------------------------------------
# Regions
# ----------------------------------------------------------------------------------------------
def vertex_areas(vertices, faces):
    import numpy as np

    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    out = np.zeros(len(vertices))
    for i in range(3):
        np.add.at(out, faces[:, i], area / 3.0)
    return out


def mirror_map(vertices):
    import numpy as np
    from scipy.spatial import cKDTree

    tree = cKDTree(vertices)
    distance, index = tree.query(vertices * np.array([-1.0, 1.0, 1.0]))
    assert distance.max() < 1e-4, f"mesh is not mirror-symmetric ({distance.max()} m)"
    assert np.all(index[index] == np.arange(len(index))), "mirror map is not an involution"
    return index.astype(np.uint32)


def weighted_kmeans(points, weights, k, iterations=100):
    """Area-weighted Lloyd iterations from a deterministic farthest-point start."""
    import numpy as np

    if k == 1:
        return np.zeros(len(points), dtype=np.int64)
    centroid = (points * weights[:, None]).sum(0) / weights.sum()
    centres = [points[np.argmax(((points - centroid) ** 2).sum(1))]]
    for _ in range(1, k):
        d = np.min([((points - c) ** 2).sum(1) for c in centres], axis=0)
        centres.append(points[np.argmax(d * weights)])
    centres = np.array(centres)
    labels = None
    for _ in range(iterations):
        d = ((points[:, None, :] - centres[None]) ** 2).sum(-1)
        new = np.argmin(d, axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            sel = labels == j
            if sel.any():
                centres[j] = (points[sel] * weights[sel, None]).sum(0) / weights[sel].sum()
    assert len(np.unique(labels)) == k, "k-means left an empty cluster"
    return labels


def ordered(labels, points, weights, k):
    """Renumber clusters top to bottom (then front to back) so names are stable."""
    import numpy as np

    centres = np.array([(points[labels == j] * weights[labels == j, None]).sum(0) / weights[labels == j].sum() for j in range(k)])
    order = sorted(range(k), key=lambda j: (-round(centres[j][2], 3), centres[j][1]))
    remap = np.empty(k, dtype=np.int64)
    remap[order] = np.arange(k)
    return remap[labels]


def make_regions(model):
    """75 contact regions on the rest mesh at the default shape: vertex labels, names, mirror."""
    import numpy as np

    rest = model()["rest_vertices"][0].detach().numpy()
    faces = model.faces.numpy().astype(np.int64)
    bones = list(model.bone_labels)
    weights = model.vertex_bone_weights.numpy()
    indices = model.vertex_bone_indices.numpy()
    V = len(rest)
    mirror = mirror_map(rest)
    area = vertex_areas(rest, faces)
    x = rest[:, 0]
    eps = 1e-6

    part_names = list(CENTRAL_PARTS) + [f"{p}.{s}" for p in SIDED_PARTS for s in ("L", "R")]
    bone_part = {}
    for part, (names, _, _) in CENTRAL_PARTS.items():
        for name in names:
            bone_part[name] = part
    for part, (prefixes, _) in SIDED_PARTS.items():
        for name in bones:
            for prefix in prefixes:
                if name.startswith(prefix) and name[-2:] in (".L", ".R"):
                    bone_part[name] = f"{part}.{name[-1]}"
    missing = [b for b in bones if b not in bone_part]
    assert not missing, f"bones without a part: {missing}"

    # Dominant bone per vertex, summed per part.
    part_weight = np.zeros((V, len(part_names)))
    for v in range(V):
        for j in range(indices.shape[1]):
            if weights[v, j] > 0:
                part_weight[v, part_names.index(bone_part[bones[indices[v, j]]])] += weights[v, j]
    part = np.argmax(part_weight, axis=1)
    central = len(CENTRAL_PARTS)
    midline = np.abs(x) < eps
    for v in np.nonzero(midline)[0]:
        if part[v] >= central:
            part[v] = int(np.argmax(part_weight[v, :central]))
    # Left side (+X) and the midline decide; the right side mirrors.
    def mirror_part(p):
        if p < central:
            return p
        name = part_names[p]
        return part_names.index(name[:-1] + ("R" if name.endswith("L") else "L"))

    right = x < -eps
    part[right] = [mirror_part(p) for p in part[mirror[right]]]

    region_names = []
    label = np.full(V, -1, dtype=np.int64)
    half = x > -eps  # the left half including the midline
    for p, (pname, (_, n_mid, n_pairs)) in enumerate(CENTRAL_PARTS.items()):
        sel = np.nonzero((part == p) & half)[0]
        folded = rest[sel]
        ax = np.abs(folded[:, 0])
        if n_pairs == 0:
            band = np.ones(len(sel), dtype=bool)
        else:
            # The midline band holds n_mid / (n_mid + 2 n_pairs) of the part's area.
            frac = n_mid / (n_mid + 2 * n_pairs)
            order = np.argsort(ax)
            cum = np.cumsum(area[sel][order]) / area[sel].sum()
            width = ax[order][np.searchsorted(cum, frac)]
            band = ax <= width
            band |= ax < eps
        mid = ordered(weighted_kmeans(folded[band], area[sel][band], n_mid), folded[band], area[sel][band], n_mid)
        base = len(region_names)
        region_names += [f"{pname}.{i + 1}" for i in range(n_mid)]
        label[sel[band]] = base + mid
        if n_pairs:
            lat = ~band
            lab = ordered(weighted_kmeans(folded[lat], area[sel][lat], n_pairs), folded[lat], area[sel][lat], n_pairs)
            base = len(region_names)
            region_names += [f"{pname}.L.{i + 1}" for i in range(n_pairs)]
            region_names += [f"{pname}.R.{i + 1}" for i in range(n_pairs)]
            label[sel[lat]] = base + lab
    for pname, (_, n) in SIDED_PARTS.items():
        p = part_names.index(f"{pname}.L")
        sel = np.nonzero((part == p) & (x > eps))[0]
        lab = ordered(weighted_kmeans(rest[sel], area[sel], n), rest[sel], area[sel], n)
        base = len(region_names)
        region_names += [f"{pname}.L.{i + 1}" for i in range(n)]
        region_names += [f"{pname}.R.{i + 1}" for i in range(n)]
        label[sel] = base + lab
    assert len(region_names) == N_REGIONS, len(region_names)

    def mirror_region(r):
        name = region_names[r]
        if ".L." in name:
            return region_names.index(name.replace(".L.", ".R."))
        if ".R." in name:
            return region_names.index(name.replace(".R.", ".L."))
        return r

    region_mirror = np.array([mirror_region(r) for r in range(N_REGIONS)], dtype=np.uint8)
    # The right side: mirror of the left (the midline regions map to themselves).
    right = np.nonzero(x < -eps)[0]
    label[right] = region_mirror[label[mirror[right]]]
    assert (label >= 0).all()
    assert np.array_equal(label[mirror], region_mirror[label]), "regions are not symmetric"
    return label.astype(np.uint8), region_names, region_mirror, mirror, rest


def face_labels(vertex_label, faces, region_area):
    """A face belongs to the region most of its corners belong to; with three different corner
    regions, to the largest of them (mirror pairs have equal areas, so this stays symmetric)."""
    import numpy as np

    out = np.empty(len(faces), dtype=np.uint8)
    for f, (a, b, c) in enumerate(vertex_label[faces]):
        if a == b or a == c:
            out[f] = a
        elif b == c:
            out[f] = b
        else:
            out[f] = max((a, b, c), key=lambda r: (region_area[r], -int(r)))
    return out


def transfer_regions(source_rest, source_label, target_rest, target_mirror, region_mirror):
    """Label each target vertex by its nearest source vertex (rest pose, default shape), on the
    left half and the midline; the right half mirrors."""
    import numpy as np
    from scipy.spatial import cKDTree

    self_symmetric = region_mirror[source_label] == source_label
    x = target_rest[:, 0]
    eps = 1e-6
    label = np.full(len(target_rest), -1, dtype=np.int64)
    tree = cKDTree(source_rest)
    left = x > eps
    label[left] = source_label[tree.query(target_rest[left])[1]]
    mid = np.abs(x) <= eps
    if mid.any():
        ids = np.nonzero(self_symmetric)[0]
        label[mid] = source_label[ids[cKDTree(source_rest[ids]).query(target_rest[mid])[1]]]
    right = x < -eps
    label[right] = region_mirror[label[target_mirror[right]]]
    # A region too small for the coarse mesh gets the target vertex nearest its centre (pairs alike).
    for r in range(N_REGIONS):
        if (label == r).any() or region_mirror[r] < r:
            continue
        centre = source_rest[source_label == r].mean(0)
        candidates = np.nonzero(x >= -eps if region_mirror[r] == r else x > eps)[0]
        v = candidates[np.argmin(((target_rest[candidates] - centre) ** 2).sum(1))]
        label[v] = r
        if region_mirror[r] != r:
            label[target_mirror[v]] = region_mirror[r]
    assert (label >= 0).all()
    return label.astype(np.uint8)


# ----------------------------------------------------------------------------------------------
# Export
# ----------------------------------------------------------------------------------------------
def skinning_csr(model):
    import numpy as np

    w = model.vertex_bone_weights.numpy()
    j = model.vertex_bone_indices.numpy()
    offsets = [0]
    bones, weights = [], []
    for v in range(len(w)):
        nz = np.nonzero(w[v] > 0)[0]
        bones.extend(j[v, nz].tolist())
        weights.extend(w[v, nz].tolist())
        offsets.append(len(bones))
    return (
        np.asarray(offsets, dtype=np.uint32),
        np.asarray(bones, dtype=np.uint16),
        np.asarray(weights, dtype=np.float32),
    )


def export_topology(topology, model, keypoints, regions, out_dir):
    import numpy as np

    labels, region_names, region_mirror, mirror = regions
    free_mask, scale, anchors = shape_mapping(model)
    faces = model.faces.numpy().astype(np.uint32)
    rest = model()["rest_vertices"][0].detach().numpy()
    region_area = np.bincount(labels, weights=vertex_areas(rest, faces.astype(np.int64)), minlength=N_REGIONS)
    flabels = face_labels(labels, faces.astype(np.int64), region_area)
    skin_offsets, skin_bones, skin_weights = skinning_csr(model)
    kp_offsets, kp_vertices, kp_weights, kp_dist = keypoints[0]
    f32 = lambda t: np.ascontiguousarray(t.detach().numpy() if hasattr(t, "detach") else t, dtype=np.float32)  # noqa: E731
    tensors = {
        "template_vertices": f32(model.template_vertices),
        "faces": np.ascontiguousarray(faces),
        "shape_basis": f32(model.blendshapes),
        "shape_projection": f32(model.phenotype_blendshape_projection),
        "shape_variation_mask": np.ascontiguousarray(free_mask.numpy().astype(np.uint8)),
        "shape_target_scale": np.ascontiguousarray(scale.numpy().astype(np.float64)),
        "joint_template": f32(model.template_bone_heads),
        "joint_basis": f32(model.bone_heads_blendshapes),
        "orientation_template": f32(model.bone_template_orientation_matrices),
        "orientation_basis": f32(model.bone_orientation_blendshapes),
        "reference_orientations": f32(model.reference_bone_orientations),
        "parents": np.asarray(model.bone_parents, dtype=np.int32),
        "skin_offsets": skin_offsets,
        "skin_bones": skin_bones,
        "skin_weights": skin_weights,
        "keypoint_offsets": kp_offsets,
        "keypoint_vertices": kp_vertices,
        "keypoint_weights": kp_weights.astype(np.float32),
        "vertex_regions": labels,
        "face_regions": flabels,
        "region_mirror": region_mirror,
        "vertex_mirror": mirror,
    }
    for label in anchors:
        tensors[f"shape_anchors_{label}"] = anchors[label].numpy().astype(np.float64)
    metadata = {
        "format": FORMAT_NAME,
        "format_version": str(FORMAT_VERSION),
        "source": f"anny=={ANNY_VERSION} Anny(rig={RIG!r}, topology={topology!r}, phenotypes='default', "
        "phenotype_blendshapes='compact', pose_parameterization='local-ref')",
        "topology": topology,
        "licences": json.dumps(LICENCES),
        "bone_names": json.dumps(list(model.bone_labels)),
        "keypoint_names": json.dumps(keypoints[1]),
        "phenotype_names": json.dumps(list(model.phenotype_labels)),
        "region_names": json.dumps(region_names),
        "fitted_bones": json.dumps(FITTED_BONES),
        "keypoint_transfer_max_distance_m": f"{kp_dist:.6g}",
    }
    path = out_dir / f"anny_{topology}.safetensors"
    save_safetensors(path, tensors, metadata)
    return path


def check_shape_mapping(model, rng):
    import numpy as np
    import torch

    free_mask, scale, anchors = shape_mapping(model)
    projection = model.phenotype_blendshape_projection.numpy()
    worst = 0.0
    for _ in range(20):
        p = rng.uniform(0, 1, 6)
        p[rng.uniform(size=6) < 0.2] = rng.choice([0.0, 0.5, 1.0])
        ours = phenotype_to_coefficients(p, free_mask, scale, anchors, projection)
        theirs = model._get_phenotype_blendshape_coefficients(
            torch.tensor(p[None]), torch.zeros((1, 0), dtype=torch.float64), torch.zeros((1, 0), dtype=torch.float64)
        )[0].numpy()
        worst = max(worst, float(np.abs(ours - theirs).max()))
    assert worst < 1e-12, worst
    return worst


def random_cases(model, rng, n_cases):
    """Random phenotypes and poses: fitted bones up to ~0.6 rad, and in the last case every bone."""
    import numpy as np

    bones = list(model.bone_labels)
    cases = []
    for c in range(n_cases):
        phen = rng.uniform(0.0, 1.0, 6)
        rotations = np.zeros((len(bones), 3))
        all_bones = c == n_cases - 1
        for b, name in enumerate(bones):
            if all_bones or name in FITTED_BONES:
                axis = rng.normal(size=3)
                axis /= np.linalg.norm(axis)
                rotations[b] = axis * rng.uniform(0.0, 1.2 if name == "root" else 0.6)
        translation = rng.uniform(-1.0, 1.0, 3)
        cases.append((phen, rotations, translation))
    return cases


def anny_pose(model, phen, rotations, translation):
    import roma
    import torch

    delta = torch.eye(4, dtype=torch.float64).repeat(1, len(rotations), 1, 1)
    delta[0, :, :3, :3] = roma.rotvec_to_rotmat(torch.tensor(rotations))
    delta[0, 0, :3, 3] = torch.tensor(translation)
    out = model(pose_parameters=delta, phenotype_kwargs=torch.tensor(phen[None]))
    return out


def write_fixtures(topology, model, cases, keypoint_csr, source, source_weights, fixtures_dir):
    import numpy as np
    import torch

    offsets, cols, vals = keypoint_csr
    shapes, rots, trans, verts, joints, kps, kps_source = [], [], [], [], [], [], []
    for phen, rotations, translation in cases:
        out = anny_pose(model, phen, rotations, translation)
        v = out["vertices"][0].detach().numpy()
        kp = np.stack([(vals[offsets[k] : offsets[k + 1], None] * v[cols[offsets[k] : offsets[k + 1]]]).sum(0) for k in range(len(offsets) - 1)])
        src = anny_pose(source, phen, rotations, translation)["vertices"][0].detach()
        kp_src = torch.einsum("kv,vd->kd", source_weights, src).numpy()
        shapes.append(phen)
        rots.append(rotations)
        trans.append(translation)
        verts.append(v)
        joints.append(out["bone_poses"][0, :, :3, 3].detach().numpy())
        kps.append(kp)
        kps_source.append(kp_src)
    tensors = {
        "phenotypes": np.array(shapes),
        "rotations": np.array(rots),
        "translations": np.array(trans),
        "vertices": np.array(verts, dtype=np.float32),
        "joints": np.array(joints, dtype=np.float32),
        "keypoints": np.array(kps, dtype=np.float32),
        "keypoints_anny_topology": np.array(kps_source, dtype=np.float32),
    }
    meta = {
        "source": f"anny=={ANNY_VERSION} Anny(rig={RIG!r}, topology={topology!r}), float64, lbs",
        "note": "keypoints: the transferred regressor applied to Anny's posed vertices; "
        "keypoints_anny_topology: Anny's own COCO regressor on its 'anny' topology, same pose",
    }
    path = fixtures_dir / f"anny_{topology}_fixtures.safetensors"
    save_safetensors(path, tensors, meta)
    err = np.abs(np.array(kps) - np.array(kps_source))
    print(f"  keypoint transfer error vs anny topology: mean {np.linalg.norm(np.array(kps) - np.array(kps_source), axis=-1).mean() * 1e3:.3f} mm, max {err.max() * 1e3:.3f} mm")
    return path


_DTYPES = {
    "float64": "F64", "float32": "F32", "float16": "F16", "int64": "I64", "int32": "I32",
    "uint32": "U32", "uint16": "U16", "uint8": "U8",
}  # fmt: skip


def save_safetensors(path, tensors, metadata):
    """Write a safetensors file deterministically (sorted keys), so that re-running the export
    reproduces the committed files byte for byte (the `safetensors` package orders the metadata
    of its header by a hash map)."""
    import numpy as np

    header = {"__metadata__": dict(sorted(metadata.items()))}
    offset = 0
    blobs = []
    for name in sorted(tensors):
        array = np.ascontiguousarray(tensors[name])
        data = array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
        header[name] = {
            "dtype": _DTYPES[array.dtype.name],
            "shape": list(array.shape),
            "data_offsets": [offset, offset + len(data)],
        }
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(len(text).to_bytes(8, "little"))
        f.write(text)
        for blob in blobs:
            f.write(blob)


def render_regions(path, title, vertices, faces, vertex_labels, face_region, region_names, region_mirror):
    """Front and back orthographic views of the rest mesh, faces coloured by region (mirror
    pairs share a colour), Lambert-shaded, region names at their centres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import PolyCollection

    rng = np.random.default_rng(7)
    palette = plt.get_cmap("tab20")(np.arange(20))[:, :3]
    palette = np.concatenate([palette, plt.get_cmap("tab20b")(np.arange(20))[:, :3]])
    rng.shuffle(palette)
    colour = np.zeros((len(region_names), 3))
    pair = 0
    for r in range(len(region_names)):
        if region_mirror[r] >= r:
            colour[r] = palette[pair % len(palette)]
            colour[region_mirror[r]] = colour[r]
            pair += 1
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    fig, axes = plt.subplots(1, 2, figsize=(14, 11))
    for ax, (view, sign) in zip(axes, [("front (-Y)", -1.0), ("back (+Y)", 1.0)]):
        facing = normals[:, 1] * sign > 0
        # Screen x: the viewer's right. From the front the body's left (+X) is on the viewer's right.
        sx = tri[..., 0] * (-sign)
        sy = tri[..., 2]
        depth = tri[..., 1].mean(1) * -sign  # larger = farther from the viewer
        order = np.argsort(-depth[facing])
        ids = np.nonzero(facing)[0][order]
        shade = 0.35 + 0.65 * np.abs(normals[ids] @ np.array([0.3 * -sign, sign, 0.4]) / np.linalg.norm([0.3, 1.0, 0.4]))
        polys = np.stack([sx[ids], sy[ids]], -1)
        ax.add_collection(PolyCollection(polys, facecolors=colour[face_region[ids]] * shade[:, None], edgecolors="none"))
        areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        for r, name in enumerate(region_names):
            in_region = face_region == r
            toward = areas[in_region & facing].sum()
            away = areas[in_region & ~facing].sum()
            if toward >= 0.5 * away:
                c = (tri[in_region & facing].mean(1) * areas[in_region & facing, None]).sum(0) / max(toward, 1e-12)
                ax.text(c[0] * (-sign), c[2], name, fontsize=5.5, ha="center", va="center")
        ax.set_xlim(sx.min() - 0.05, sx.max() + 0.05)
        ax.set_ylim(sy.min() - 0.05, sy.max() + 0.05)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(view)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------
# Garment binding: the MakeHuman base mesh (19,158 vertices) expressed on the `notoes` surface
# ----------------------------------------------------------------------------------------------
def closest_on_triangles(points, tris):
    """Closest point of each point on its triangle (rows paired); returns barycentrics (n, 3)."""
    import numpy as np

    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    ab, ac, ap = b - a, c - a, points - a
    d00 = (ab * ab).sum(1)
    d01 = (ab * ac).sum(1)
    d11 = (ac * ac).sum(1)
    d20 = (ap * ab).sum(1)
    d21 = (ap * ac).sum(1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - v - w, v, w], 1)
    # Outside the triangle: clamp by projecting on the three edges and keeping the nearest.
    outside = (bary < 0).any(1)
    if outside.any():
        best = np.full(len(points), np.inf)
        result = bary.copy()
        for i, j in ((0, 1), (1, 2), (2, 0)):
            p, q = tris[:, i], tris[:, j]
            t = np.clip(((points - p) * (q - p)).sum(1) / np.maximum(((q - p) ** 2).sum(1), 1e-30), 0, 1)
            x = p + t[:, None] * (q - p)
            d = ((points - x) ** 2).sum(1)
            better = outside & (d < best)
            best = np.where(better, d, best)
            e = np.zeros((len(points), 3))
            e[:, i] = 1 - t
            e[:, j] = t
            result[better] = e[better]
        bary = result
    return bary


def export_garment_binding(path):
    """Write, for every vertex of Anny's `makehuman` topology (the hm08 base mesh that `.mhclo`
    garments bind to), its closest point on the `notoes` rest surface (face, barycentrics) and its
    signed offset along the interpolated vertex normal there, at the default shape; and, for every
    `notoes` vertex, its nearest base-mesh vertex (to carry `.mhclo` `delete_verts` over).
    Used by `troupe-synth` (see docs/synth.md)."""
    import numpy as np
    from scipy.spatial import cKDTree

    base = build("makehuman")
    notoes = build("notoes")
    b = base()["rest_vertices"][0].detach().numpy()
    n = notoes()["rest_vertices"][0].detach().numpy()
    faces = notoes.faces.numpy().astype(np.int64)
    fn = np.cross(n[faces[:, 1]] - n[faces[:, 0]], n[faces[:, 2]] - n[faces[:, 0]])
    vn = np.zeros_like(n)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    # Candidate faces: those around the 8 nearest notoes vertices.
    vertex_faces = [[] for _ in range(len(n))]
    for f, tri in enumerate(faces):
        for v in tri:
            vertex_faces[v].append(f)
    _, near = cKDTree(n).query(b, k=8)
    best_d = np.full(len(b), np.inf)
    best_f = np.zeros(len(b), dtype=np.int64)
    best_bary = np.zeros((len(b), 3))
    cands = [sorted({f for v in row for f in vertex_faces[v]}) for row in near]
    width = max(len(c) for c in cands)
    for slot in range(width):
        f = np.array([c[slot] if slot < len(c) else c[0] for c in cands])
        bary = closest_on_triangles(b, n[faces[f]])
        x = (bary[:, :, None] * n[faces[f]]).sum(1)
        d = ((b - x) ** 2).sum(1)
        better = d < best_d - 1e-18
        best_d[better], best_f[better], best_bary[better] = d[better], f[better], bary[better]
    x = (best_bary[:, :, None] * n[faces[best_f]]).sum(1)
    normal = (best_bary[:, :, None] * vn[faces[best_f]]).sum(1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offset = ((b - x) * normal).sum(1)
    residual = np.linalg.norm(b - (x + offset[:, None] * normal), axis=1)
    reverse_d, reverse = cKDTree(b).query(n)
    print(f"garment binding: {len(b)} base vertices; |offset| median {np.median(np.abs(offset)) * 1e3:.2f} mm, "
          f"max {np.abs(offset).max() * 1e3:.1f} mm; tangential residual max {residual.max() * 1e3:.3f} mm; "
          f"notoes->base nearest max {reverse_d.max() * 1e3:.3f} mm")
    tensors = {
        "base_face": best_f.astype(np.uint32),
        "base_barycentric": best_bary.astype(np.float32),
        "base_normal_offset": offset.astype(np.float32),
        "base_rest_vertices": b.astype(np.float32),
        "notoes_nearest_base": reverse.astype(np.uint32),
    }
    metadata = {
        "format": "troupe-garment-binding",
        "format_version": "1",
        "source": f"anny=={ANNY_VERSION} Anny(rig={RIG!r}, topology='makehuman') and topology='notoes', "
        "default phenotypes, rest pose",
        "licences": json.dumps(LICENCES),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    save_safetensors(path, tensors, metadata)
    print(f"{sha256(path)}  {path.relative_to(REPO)}  ({path.stat().st_size / 1e6:.2f} MB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="models/body", help="output folder (default models/body)")
    parser.add_argument("--fixtures", default="body/tests/fixtures", help="fixture folder")
    parser.add_argument("--cases", type=int, default=3, help="random poses per fixture file")
    parser.add_argument("--seed", type=int, default=20240107)
    parser.add_argument("--render", default="docs", help="folder for the region pictures ('' to skip)")
    parser.add_argument("--garment-binding", default="", help="write only the MakeHuman base-mesh -> notoes "
                        "garment binding to this file (e.g. assets/makehuman/base_on_notoes.safetensors) and stop")
    args = parser.parse_args()
    ensure_venv()
    if args.garment_binding:
        __import__("torch").set_grad_enabled(False)
        export_garment_binding(REPO / args.garment_binding)
        return

    import numpy as np
    import torch

    torch.set_grad_enabled(False)
    out_dir = REPO / args.out
    fixtures_dir = REPO / args.fixtures
    out_dir.mkdir(parents=True, exist_ok=True)
    fixtures_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)

    print("building Anny models (the first run parses ~1,100 target files, ~2 min) ...", flush=True)
    source, source_weights, keypoint_names = keypoint_regressor_on_source()
    models = {t: build(t) for t in TOPOLOGIES}
    print(f"shape mapping check: max coefficient error {check_shape_mapping(models['notoes'], rng):.2e}")

    labels, region_names, region_mirror, mirror, notoes_rest = make_regions(models["notoes"])
    regions = {"notoes": (labels, region_names, region_mirror, mirror)}
    for t in TOPOLOGIES[1:]:
        rest = models[t]()["rest_vertices"][0].detach().numpy()
        m = mirror_map(rest)
        lab = transfer_regions(notoes_rest, labels, rest, m, region_mirror)
        assert np.array_equal(lab[m], region_mirror[lab])
        regions[t] = (lab, region_names, region_mirror, m)

    cases = random_cases(models["notoes"], rng, args.cases)
    written = []
    for t in TOPOLOGIES:
        model = models[t]
        kp = transfer_keypoints(source, source_weights, model)
        print(f"{t}: {model.template_vertices.shape[0]} vertices, keypoint projection max distance {kp[3] * 1e3:.3f} mm")
        counts = np.bincount(regions[t][0], minlength=N_REGIONS)
        print(f"  region vertex counts: min {counts.min()}, max {counts.max()}")
        written.append(export_topology(t, model, (kp, keypoint_names), regions[t], out_dir))
        written.append(write_fixtures(t, model, cases, kp[:3], source, source_weights, fixtures_dir))
    if args.render:
        import numpy as np

        for t in TOPOLOGIES:
            rest = models[t]()["rest_vertices"][0].detach().numpy()
            faces = models[t].faces.numpy().astype(np.int64)
            lab, names, mirror_r, _ = regions[t]
            area = np.bincount(lab, weights=vertex_areas(rest, faces), minlength=N_REGIONS)
            suffix = "" if t == "notoes" else f"-{t.split('_')[-1]}"
            picture = REPO / args.render / f"body-regions{suffix}.png"
            picture.parent.mkdir(parents=True, exist_ok=True)
            render_regions(picture, f"Troupe's 75 contact regions on Anny '{t}' (rest pose, default shape)", rest, faces, lab, face_labels(lab, faces, area), names, mirror_r)
            print(f"wrote {picture.relative_to(REPO)}")
    for path in written:
        print(f"{sha256(path)}  {path.relative_to(REPO)}  ({path.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
