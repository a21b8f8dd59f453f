"""The proximity contact baseline of `troupe-contact` (stages/contact/src/lib.rs, the default
`method = "proximity"`) in numpy, as a Troupe stage: per pair of people, the closest distance
between each region pair of their initial bodies (depth discounted, 0 where a vertex lies inside
the other body), optionally the part masks' 2D adjacency, and the logistic from distance to
probability. Same algorithm, same float32 arithmetic in the same order, the same `expf` (the C
library's, which Rust's `f32::exp` calls) and the same tie-breaking as the Rust grid search, so the
Contacts it sends are the Rust stage's, bit for bit (tests/tests/python.rs checks it).

Run it from a graph: `exec = "../../python/examples/contact_proximity.py"` (graph/graphs/contact_python.toml).
"""

from __future__ import annotations

import ctypes
import json
import os
import sys

import numpy as np

from troupe_stage import Contacts, Frame, Input, Meshes, People, stage

R = 75  # REGION_COUNT
f32 = np.float32
_libm = ctypes.CDLL("libm.so.6")
_libm.expf.restype = ctypes.c_float
_libm.expf.argtypes = [ctypes.c_float]
_expf = np.frompyfunc(lambda x: _libm.expf(x), 1, 1)


def expf(x: np.ndarray) -> np.ndarray:
    return _expf(np.asarray(x, f32)).astype(f32) if np.size(x) else np.asarray(x, f32)


DEFAULTS = {
    "method": "proximity",
    "model": "models/contact/contact_net.onnx",
    "threads": 1,
    "contact_distance_m": 0.01,
    "distance_scale_m": 0.004,
    "depth_discount": 3.0,
    "max_distance_m": 0.15,
    "offset_tolerance_m": 0.05,
    "adjacency_px": 3,
    "adjacency_weight": 0.0,
    "adjacency_pixels": 8.0,
    "min_adjacent_pixels": 0,
    "vertex_stride": 1,
    "max_pairs": 15,
    "threshold": 0.5,
    "write_json": True,
}


class Prepared:
    """A body for distance queries: strided vertices in discounted coordinates, regions, normals."""

    def __init__(self, positions: np.ndarray, triangles: np.ndarray, labels: np.ndarray, c: dict):
        v = len(positions)
        normals = np.zeros((v, 3), f32)
        tri = triangles.astype(np.int64)
        tri = tri[(tri < v).all(axis=1)]
        a, b, cc = positions[tri[:, 0]], positions[tri[:, 1]], positions[tri[:, 2]]
        u, w = b - a, cc - a
        face = np.stack(
            [
                u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1],
                u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2],
                u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0],
            ],
            axis=1,
        ).astype(f32)
        # per vertex in triangle order, as the Rust loop adds them
        np.add.at(normals, tri.reshape(-1), np.repeat(face, 3, axis=0))
        dd = f32(c["depth_discount"])
        k = f32(1.0) / dd
        idx = np.arange(0, v, int(c["vertex_stride"]))
        regions = labels[idx].astype(np.int64)
        keep = (regions < R) & np.isfinite(positions[idx]).all(axis=1)
        idx = idx[keep]
        self.points = positions[idx].astype(f32, copy=True)
        self.points[:, 2] *= k
        self.regions = regions[keep]
        self.normals = normals[idx].copy()
        self.normals[:, 2] *= dd
        if len(self.points):
            self.lo, self.hi = self.points.min(axis=0), self.points.max(axis=0)
        else:
            self.lo = np.full(3, np.inf, f32)
            self.hi = np.full(3, -np.inf, f32)


def box_gap(a: Prepared, b: Prepared) -> f32:
    s = f32(0.0)
    for d in range(3):
        g = max(max(f32(a.lo[d] - b.hi[d]), f32(b.lo[d] - a.hi[d])), f32(0.0))
        s = f32(s + f32(g * g))
    return f32(np.sqrt(s))


def search_distance(c: dict) -> f32:
    reach = f32(c["contact_distance_m"]) + f32(
        f32(f32(c["adjacency_weight"]) + f32(7.0)) * f32(c["distance_scale_m"])
    )
    return f32(c["offset_tolerance_m"]) + min(f32(c["max_distance_m"]), f32(reach))


def _coords(points: np.ndarray, origin: np.ndarray, cell: f32) -> np.ndarray:
    return np.floor((points - origin) / cell).astype(np.int64)


def inside(p: np.ndarray, q: np.ndarray, n: np.ndarray) -> np.ndarray:
    d = p - q
    return (d[:, 0] * n[:, 0] + d[:, 1] * n[:, 1]) + d[:, 2] * n[:, 2] < 0


def region_distances(a: Prepared, b: Prepared, lo, hi, max_d: f32) -> np.ndarray:
    """Squared closest distances per region pair (75 x 75, row: region of a) below `max_d`, with 0
    where a vertex lies inside the other body: the Rust `Grid` + `region_distances`, vectorised."""
    d2 = np.full(R * R, np.inf, f32)
    extent = f32(0.0)
    for d in range(3):
        extent = max(extent, f32(hi[d] - lo[d]))
    cell = max(f32(max_d), f32(extent / f32(128.0)))
    dims = np.array(
        [int(max(np.floor(f32(hi[d] - lo[d]) / cell), 0.0)) + 1 for d in range(3)], np.int64
    )
    cb = _coords(b.points, lo, cell)
    in_grid = ((cb >= 0) & (cb < dims)).all(axis=1)
    lin = (cb[:, 2] * dims[1] + cb[:, 1]) * dims[0] + cb[:, 0]
    b_in = np.nonzero(in_grid)[0]
    items = b_in[np.argsort(lin[b_in], kind="stable")]  # by cell, then index: the Rust order
    cells = int(dims.prod())
    starts = np.zeros(cells + 1, np.int64)
    np.cumsum(np.bincount(lin[b_in], minlength=cells), out=starts[1:])
    ca = _coords(a.points, lo, cell)
    # a's points whose 27 cells can meet the grid
    near = ((ca >= -1) & (ca <= dims)).all(axis=1)
    max2 = f32(max_d * max_d)
    best_b_e = np.full(len(b.points), max2, f32)
    best_b_a = np.full(len(b.points), -1, np.int64)
    a_all = np.nonzero(near)[0]
    for chunk in np.array_split(a_all, max(1, len(a_all) // 2048)):
        if not len(chunk):
            continue
        ai_list, s_list, e_list = [], [], []
        c = ca[chunk]
        x0 = np.maximum(c[:, 0] - 1, 0)
        x1 = np.minimum(c[:, 0] + 1, dims[0] - 1)
        for dz in (-1, 0, 1):
            z = c[:, 2] + dz
            for dy in (-1, 0, 1):
                y = c[:, 1] + dy
                ok = (z >= 0) & (z < dims[2]) & (y >= 0) & (y < dims[1]) & (x1 >= x0)
                row = (z * dims[1] + y) * dims[0]
                s = starts[np.where(ok, row + x0, 0)]
                e = starts[np.where(ok, row + x1 + 1, 0)]
                ai_list.append(chunk[ok])
                s_list.append(s[ok])
                e_list.append(e[ok])
        ai = np.concatenate(ai_list)
        s = np.concatenate(s_list)
        lens = np.concatenate(e_list) - s
        total = int(lens.sum())
        if total == 0:
            continue
        pa = np.repeat(ai, lens)
        rank = np.arange(total) - np.repeat(np.cumsum(lens) - lens, lens) + np.repeat(s, lens)
        pb = items[rank]
        diff = a.points[pa] - b.points[pb]
        e2 = (diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]) + diff[:, 2] * diff[:, 2]
        close = e2 < max2
        pa, pb, rank, e2 = pa[close], pb[close], rank[close], e2[close]
        if not len(pa):
            continue
        flat = a.regions[pa] * R + b.regions[pb]
        np.minimum.at(d2, flat, e2)
        # each a point's nearest b point: least distance, then first in the grid's order
        order = np.lexsort((rank, e2, pa))
        first = np.ones(len(order), bool)
        first[1:] = pa[order][1:] != pa[order][:-1]
        na, nb = pa[order][first], pb[order][first]
        ins = inside(a.points[na], b.points[nb], b.normals[nb])
        d2[a.regions[na[ins]] * R + b.regions[nb[ins]]] = 0.0
        # each b point's nearest a point so far: least distance, then the lowest a index
        order = np.lexsort((pa, e2, pb))
        first = np.ones(len(order), bool)
        first[1:] = pb[order][1:] != pb[order][:-1]
        jb, ja, je = pb[order][first], pa[order][first], e2[order][first]
        better = je < best_b_e[jb]
        best_b_e[jb[better]] = je[better]
        best_b_a[jb[better]] = ja[better]
    jb = np.nonzero(best_b_a >= 0)[0]
    ja = best_b_a[jb]
    ins = inside(b.points[jb], a.points[ja], a.normals[ja])
    d2[a.regions[ja[ins]] * R + b.regions[jb[ins]]] = 0.0
    return d2


def adjacency_counts(a: np.ndarray, b: np.ndarray, radius: int) -> np.ndarray:
    """Per region pair (r of a, s of b): pixels of r with a pixel of s within `radius`
    (Chebyshev), each distinct s counted once per pixel."""
    counts = np.zeros(R * R, np.int64)
    h, w = a.shape
    for s in np.unique(b):
        if s == 0 or s > R:
            continue
        near = b == s
        for axis in (0, 1):  # the window's max, axis by axis (clipped at the image's edge)
            grown = near.copy()
            for k in range(1, radius + 1):
                if axis == 0:
                    grown[k:] |= near[:-k]
                    grown[:-k] |= near[k:]
                else:
                    grown[:, k:] |= near[:, :-k]
                    grown[:, :-k] |= near[:, k:]
            near = grown
        ra = a[near]
        ra = ra[(ra > 0) & (ra <= R)].astype(np.int64) - 1
        np.add.at(counts, ra * R + int(s) - 1, 1)
    return counts


def estimate_pair(pa: Prepared, pb: Prepared, masks, c: dict) -> dict:
    out = {
        "probability": f32(0.0),
        "segmentation_a": np.zeros(R, f32),
        "segmentation_b": np.zeros(R, f32),
        "signature": np.zeros(R * R, f32),
    }
    if not len(pa.points) or not len(pb.points) or box_gap(pa, pb) > f32(c["max_distance_m"]):
        return out
    max_d = search_distance(c)
    lo = (np.maximum(pa.lo, pb.lo) - max_d).astype(f32)
    hi = (np.minimum(pa.hi, pb.hi) + max_d).astype(f32)
    d2 = region_distances(pa, pb, lo, hi, max_d)
    adjacency = np.zeros(R * R, np.int64)
    have_masks = masks is not None
    if have_masks and (c["adjacency_weight"] > 0 or c["min_adjacent_pixels"] > 0):
        ma, mb = masks
        r = int(c["adjacency_px"])
        adjacency = adjacency_counts(ma, mb, r) + adjacency_counts(mb, ma, r).reshape(R, R).T.reshape(-1)
    closest = f32(np.sqrt(d2.min()))
    shift = min(closest, f32(c["offset_tolerance_m"]))
    i = np.nonzero(np.isfinite(d2))[0]
    d = np.maximum(np.sqrt(d2[i]) - shift, f32(0.0))
    keep = d <= f32(c["max_distance_m"])
    if have_masks:
        keep &= adjacency[i] >= c["min_adjacent_pixels"]
    i, d = i[keep], d[keep]
    adj = f32(1.0) - expf((-adjacency[i].astype(f32)) / f32(c["adjacency_pixels"]))
    logit = (f32(c["contact_distance_m"]) - d) / f32(c["distance_scale_m"]) + f32(
        c["adjacency_weight"]
    ) * adj
    p = f32(1.0) / (f32(1.0) + expf(-logit))
    out["signature"][i] = p
    np.maximum.at(out["segmentation_a"], i // R, p)
    np.maximum.at(out["segmentation_b"], i % R, p)
    out["probability"] = f32(p.max()) if len(p) else f32(0.0)
    return out


def person_inputs(people, meshes) -> tuple[list[dict], list[int]]:
    """Each person with a labelled Body mesh (else any labelled mesh), as `person_inputs` in Rust."""
    h, w = (people.part_masks.shape[1:] if people.part_masks.ndim == 3 else (0, 0))
    inputs, missing = [], []
    labelled = len(meshes.vertex_labels) > 0
    for i, p in enumerate(people.persons):
        pid = int(p["person_id"])
        views = [k for k in range(len(meshes.meshes)) if labelled and meshes.meshes[k]["person_id"] == pid]
        body = [k for k in views if meshes.meshes[k]["kind"] == 0]
        if not views:
            missing.append(pid)
            continue
        m = meshes.mesh((body or views)[0])
        mask = people.part_masks[i] if people.part_masks.ndim == 3 and h * w > 0 else None
        inputs.append({"person_id": pid, "mesh": m, "part_mask": mask})
    return inputs, missing


def estimate_all(inputs: list[dict], c: dict) -> list[dict]:
    order = sorted(range(len(inputs)), key=lambda k: inputs[k]["person_id"])
    prepared = [
        Prepared(inputs[k]["mesh"]["positions"], inputs[k]["mesh"]["triangles"], inputs[k]["mesh"]["vertex_labels"], c)
        for k in order
    ]
    pairs = [(x, y) for x in range(len(order)) for y in range(x + 1, len(order))]
    gaps = [box_gap(prepared[x], prepared[y]) for x, y in pairs]
    chosen = set(sorted(range(len(pairs)), key=lambda k: gaps[k])[: int(c["max_pairs"])])
    out = []
    for k, (x, y) in enumerate(pairs):
        a, b = inputs[order[x]], inputs[order[y]]
        masks = (a["part_mask"], b["part_mask"])
        masks = None if masks[0] is None or masks[1] is None else masks
        est = estimate_pair(prepared[x], prepared[y], masks, c) if k in chosen else estimate_pair.none()
        est.update(person_a=a["person_id"], person_b=b["person_id"])
        out.append(est)
    return out


def _none() -> dict:
    return {
        "probability": f32(0.0),
        "segmentation_a": np.zeros(R, f32),
        "segmentation_b": np.zeros(R, f32),
        "signature": np.zeros(R * R, f32),
    }


estimate_pair.none = _none


def frame_json(frame_index: int, threshold: float, pairs: list[dict]) -> dict:
    t = f32(threshold)
    return {
        "format": "troupe-contacts/1",
        "frame_index": frame_index,
        "threshold": float(t),
        "pairs": [
            {
                "person_a": p["person_a"],
                "person_b": p["person_b"],
                "probability": float(p["probability"]),
                "regions": [[int(i) // R, int(i) % R] for i in np.nonzero(p["signature"] >= t)[0]],
                "segmentation_a": [int(r) for r in np.nonzero(p["segmentation_a"] >= t)[0]],
                "segmentation_b": [int(r) for r in np.nonzero(p["segmentation_b"] >= t)[0]],
            }
            for p in pairs
        ],
    }


def signature_image(signature: np.ndarray, scale: int = 4) -> np.ndarray:
    """The signature as the Rust stage logs it (`stages/contact/src/log.rs`): a heat image (black,
    red, yellow, white), `scale` pixels an entry, row r = region r of a."""
    p = np.clip(signature.astype(np.float32), 0.0, 1.0) * 3.0
    rgb = np.stack([p, p - 1.0, p - 2.0], axis=-1)
    rgb = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)


@stage(
    "contact",
    "per pair of people: contact probability, 75-region segmentations and 75x75 signature "
    "(the proximity baseline of troupe-contact, in numpy)",
    inputs={"frames": Input(Frame, required=False), "people": People, "meshes": Meshes},
    outputs={"contacts": Contacts},
    config=DEFAULTS,
    paths=["model"],
)
def contact(ctx, frames, people, meshes):
    c = ctx.config
    if c["method"] != "proximity":
        raise ValueError(
            f"method = {c['method']!r}: this Python stage implements the proximity baseline only; "
            "use `exec = \"troupe-contact\"` for the learned estimator"
        )
    inputs, missing = person_inputs(people, meshes)
    for pid in missing:
        print(
            f"warning: frame {ctx.key[1]}: person {pid} has no labelled mesh; left out of the contacts",
            file=sys.stderr,
        )
    pairs = estimate_all(inputs, c)
    records = np.zeros(len(pairs), Contacts.dtype("pairs"))
    for k, p in enumerate(pairs):
        records[k] = (p["person_a"], p["person_b"], p["probability"], 0)
    msg = ctx.loan("contacts", {"pairs": len(pairs), "segmentation": len(pairs) * 2 * R, "signature": len(pairs) * R * R})
    if msg.arrays:
        msg.arrays["pairs"][:] = records
        seg = msg.arrays["segmentation"].reshape(len(pairs), 2, R)
        sig = msg.arrays["signature"].reshape(len(pairs), R * R)
        for k, p in enumerate(pairs):
            seg[k, 0], seg[k, 1], sig[k] = p["segmentation_a"], p["segmentation_b"], p["signature"]
    msg.send()
    touching = sum(p["probability"] >= f32(c["threshold"]) for p in pairs)
    summary = f"frame {ctx.key[1]}: {len(inputs)} people, {len(pairs)} pairs, {touching} in contact"
    print(f"info: {summary}", file=sys.stderr)
    if c["write_json"]:
        stream, index = ctx.key
        name = f"frame_{index:06}.json" if stream == 0 else f"stream{stream}_frame_{index:06}.json"
        folder = os.path.join(ctx.out_dir, "contacts")
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, name)
        with open(path + ".tmp", "w") as f:
            json.dump(frame_json(index, c["threshold"], pairs), f, indent=2)
        os.replace(path + ".tmp", path)
    if ctx.recorder.enabled:
        import rerun as rr

        ctx.log("contact/log", rr.TextLog(summary))
        for p in pairs:
            ctx.log(
                f"contact/signature/{p['person_a']}_{p['person_b']}",
                rr.Image(signature_image(p["signature"].reshape(R, R))),
            )


if __name__ == "__main__":
    contact.run()
