#!/usr/bin/env python3
"""How much of the depth error a `troupe eval` run shows is the people's unknown stature.

usage: python3 stages/preprocess/eval/stature_share.py DATASET EVAL_DIR [EXPORT_INDEX]
  DATASET     a `troupe synth` data set (its `personN_body.ply` are in world metres, z up)
  EVAL_DIR    the --out of `troupe eval` on it (reads EVAL_DIR/eval.json, first graph)
  EXPORT_INDEX  which export of that graph (0: the first)
For every matched person: the depth ratio error (predicted / true root depth - 1) and the true
standing height's deviation from the mean of the people (vertical extent of the true body). A
single image fixes a person's size only up to scale, so a person taller than the prior comes out
nearer; the depth error left if each prediction were rescaled by its person's true height
deviation is what the fit itself gets wrong. Standard library only.
"""
import json
import statistics as st
import struct
import sys

TYPES = {"float": "f", "uchar": "B", "ushort": "H", "int": "i", "uint": "I", "short": "h", "char": "b"}


def height(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    count = int(header.split("element vertex ")[1].split()[0])
    props = [l.split()[1:] for l in header.splitlines() if l.startswith("property") and "list" not in l]
    fmt = "<" + "".join(TYPES[t] for t, _ in props)
    z = [n for n, (_, name) in enumerate(props) if name == "z"][0]
    size = struct.calcsize(fmt)
    zs = [struct.unpack_from(fmt, data, end + i * size)[z] for i in range(count)]
    return max(zs) - min(zs)


def main():
    dataset, run = sys.argv[1], sys.argv[2]
    index = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    export = json.load(open(f"{run}/eval.json"))["graphs"][0]["exports"][index]
    rows = []
    for scene in export["scenes"]:
        for m in scene["matched"]:
            h = height(f"{dataset}/{scene['name']}/person{m['truth']}_body.ply")
            t, p = m["truth_root_m"], m["predicted_root_m"]
            rows.append((h, p[2] / t[2] - 1, m["root_error_cm"], t[2], t, p))
    mean_h = st.mean(r[0] for r in rows)
    dev = [r[0] / mean_h - 1 for r in rows]
    err = [r[1] for r in rows]
    known = [(1 + e) * (1 + d) - 1 for e, d in zip(err, dev)]
    # the predicted root moved along its camera ray by the true height's deviation
    root_known = [
        100 * sum((pi * (1 + d) - ti) ** 2 for pi, ti in zip(r[5], r[4])) ** 0.5
        for r, d in zip(rows, dev)
    ]
    print(
        f"{export['export']}: {len(rows)} people, true heights {mean_h:.3f} m +- "
        f"{100 * st.pstdev(r[0] for r in rows) / mean_h:.1f} %, true depth mean "
        f"{st.mean(r[3] for r in rows):.2f} m, root error median {st.median(r[2] for r in rows):.1f} cm (mean "
        f"{st.mean(r[2] for r in rows):.1f})"
    )
    print(
        f"  depth error median |.| {100 * st.median(abs(e) for e in err):.1f} %, correlation with "
        f"the height deviation {st.correlation(err, dev):.2f}; with each true height known "
        f"{100 * st.median(abs(k) for k in known):.1f} %, root error median "
        f"{st.median(root_known):.1f} cm (mean {st.mean(root_known):.1f})"
    )


if __name__ == "__main__":
    main()
