#!/usr/bin/env python3
"""Splits the root error of a `troupe eval` run into depth and lateral parts and compares heights.

usage: python3 stages/preprocess/eval/depth_split.py PRED_EVAL_DIR ORACLE_EVAL_DIR
  PRED_EVAL_DIR    --out of `troupe eval --graph stages/preprocess/eval/preprocess_only.toml ...`
  ORACLE_EVAL_DIR  --out of `troupe eval --graph graph/graphs/oracle.toml ...` on the same data set
Both runs keep their exported scenes under OUT/run/exports/export/. Prints one line per scene
(depth z of the truth, z error, lateral error, true -> predicted standing height) and means; then
the depth ratio left after rescaling each prediction by true / predicted height, and the ratio of
the projected vertical extents of the predicted and true bodies. Standard library only.
"""
import json
import math
import os
import statistics as st
import struct
import sys


def people(run, frame):
    s = json.load(open(f"{run}/run/exports/export/{frame}/scene.json"))
    out = {}
    for p in s["people"]:
        b = p["body"]
        # translation_m is written in the camera frame (OpenCV axes)
        out[p["person_id"]] = (b["translation_m"], b["height_m"])
    return s, out


def vertices(path):
    """PLY vertices (troupe-geometry's binary layout: xyz float, rgba uchar, label ushort), glTF axes
    turned back into OpenCV axes."""
    b = open(path, "rb").read()
    i = b.index(b"end_header\n") + 11
    n = int(b[:i].split(b"element vertex ")[1].split(b"\n")[0])
    return [
        (x, -y, -z)
        for x, y, z in (struct.unpack_from("<fff", b, i + k * 18) for k in range(n))
    ]


def main(ev, orc):
    d = json.load(open(f"{ev}/eval.json"))
    frames = sorted(os.listdir(f"{ev}/run/exports/export"))
    dz, lat, dh, ratio, rescaled, extent = [], [], [], [], [], []
    for i, sc in enumerate(d["graphs"][0]["exports"][0]["scenes"]):
        fr = frames[i]
        scene, pred = people(ev, fr)
        _, truth = people(orc, fr)
        if not os.path.dirname(scene["source"]).endswith(sc["name"]):
            sys.exit(f"{ev}: frame {fr} is {scene['source']}, not scene {sc['name']}")
        cam = scene["camera"]
        line = f"{sc['name']} truth {sc['truth_people']} found {len(sc['matched'])}"
        for m in sc["matched"]:
            P, ph = pred[m["predicted_id"]]
            T, th = truth[m["truth"]]
            z, e = abs(T[2]), abs(P[2]) - abs(T[2])
            lat.append(math.hypot(P[0] - T[0], P[1] - T[1]))
            dz.append(e)
            dh.append(ph - th)
            ratio.append(abs(P[2]) / z - 1)
            rescaled.append(abs(P[2]) * th / ph / z - 1)
            ext = []
            for path in (
                f"{ev}/run/exports/export/{fr}/person_{m['predicted_id']}_body.ply",
                f"{orc}/run/exports/export/{fr}/person_{m['truth']}_body.ply",
            ):
                vs = [cam["fy"] * y / z_ + cam["cy"] for _, y, z_ in vertices(path)]
                ext.append(max(vs) - min(vs))
            extent.append(ext[0] / ext[1])
            line += f" | z {z:.2f} dz {e:+.2f} lat {lat[-1]:.2f} h {th:.2f}->{ph:.2f}"
        print(line)
    n = len(dz)
    print(
        f"matched {n}: z error mean {100 * st.mean(dz):+.1f} cm, |.| {100 * st.mean(map(abs, dz)):.1f} cm;"
        f" lateral {100 * st.mean(lat):.1f} cm; height error mean {100 * st.mean(dh):+.1f} cm,"
        f" |.| {100 * st.mean(map(abs, dh)):.1f} cm"
    )
    print(
        f"depth ratio - 1: {100 * st.mean(ratio):+.1f} % (|.| {100 * st.mean(map(abs, ratio)):.1f} %);"
        f" rescaled by true/predicted height {100 * st.mean(rescaled):+.1f} %"
        f" (|.| {100 * st.mean(map(abs, rescaled)):.1f} %); projected vertical extent pred/truth"
        f" {st.mean(extent):.3f}"
    )


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
