#!/usr/bin/env python3
"""Shape flicker and fitting time of `troupe eval` runs of video sequences (standard library only).

    python3 stages/preprocess/eval/shape_flicker.py OUT [OUT ...]

OUT is a `troupe eval --out` folder. For every graph run under it (OUT/runs/<graph>/sequences/*, or
OUT/run/sequences/* for an eval of one graph),
over the exported scenes of consecutive frames, per person id (a track id with tracking, a per-frame
index without):
  - girth flicker: |change| of the girth phenotypes (gender, muscle, weight, proportions; Anny's
    phenotypes 0, 2, 3, 5) from one frame to the next, mean over the four, median and p90 over all
    frame pairs;
  - stature flicker: |change| of `height_m`, cm, median and p90;
  - pose jitter: the acceleration of the 17 exported 3D joints relative to the mid-hip (second
    difference over three consecutive frames, cm/frame^2, mean over the joints), median over the
    frame triples: how much the pose shakes, whatever the truth (the truth's own motions, CMU
    motion capture, are smooth; this is not an error against them);
  - fitting ms: the preprocess stage's fitting time per frame (its log), median, and per person.
"""
import glob
import json
import os
import re
import statistics
import sys

GIRTH = (0, 2, 3, 5)
FIT = re.compile(r"frame \d+: (\d+) people in [0-9.]+ ms \(.*fitting ([0-9.]+),")


def pct(values, q):
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))]


def run(folder):
    girth, stature, fit_ms, fit_per_person, jitter = [], [], [], [], []
    for seq in sorted(glob.glob(os.path.join(folder, "sequences", "*"))):
        last = {}
        joints = {}
        frames = sorted(glob.glob(os.path.join(seq, "exports", "export", "frame_*", "scene.json")))
        for f in frames:
            index = int(os.path.basename(os.path.dirname(f)).split("_")[1])
            with open(f) as fh:
                scene = json.load(fh)
            for p in scene["people"]:
                pid, body = p["person_id"], p["body"]
                shape, height = body["shape"], body["height_m"]
                if pid in last and last[pid][0] == index - 1:
                    _, s0, h0 = last[pid]
                    girth.append(sum(abs(shape[q] - s0[q]) for q in GIRTH) / len(GIRTH))
                    stature.append(100.0 * abs(height - h0))
                last[pid] = (index, shape, height)
                kp = body["keypoints_3d_opencv_m"]
                hip = [(kp[11][a] + kp[12][a]) / 2 for a in range(3)]
                rel = [[k[a] - hip[a] for a in range(3)] for k in kp]
                seen = joints.setdefault(pid, [])
                seen.append((index, rel))
                if len(seen) >= 3 and seen[-3][0] == index - 2 and seen[-2][0] == index - 1:
                    a, b, c = seen[-3][1], seen[-2][1], seen[-1][1]
                    acc = [
                        100.0 * sum((c[j][d] - 2 * b[j][d] + a[j][d]) ** 2 for d in range(3)) ** 0.5
                        for j in range(len(c))
                    ]
                    jitter.append(sum(acc) / len(acc))
                del seen[:-3]
        log = os.path.join(seq, "run.log")
        if os.path.exists(log):
            with open(log) as fh:
                for line in fh:
                    m = FIT.search(line)
                    if m:
                        n, ms = int(m.group(1)), float(m.group(2))
                        fit_ms.append(ms)
                        if n:
                            fit_per_person.append(ms / n)
    return girth, stature, fit_ms, fit_per_person, jitter


def main():
    print("| run | graph | frame pairs | girth change median | p90 | stature change cm median | p90 | pose jitter cm/frame² | fitting ms/frame (median) | per person |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for out in sys.argv[1:]:
        graphs = sorted(glob.glob(os.path.join(out, "runs", "*")))
        if os.path.isdir(os.path.join(out, "run", "sequences")):
            graphs.append(os.path.join(out, "run"))  # an eval of one graph
        for g in graphs:
            girth, stature, fit_ms, per, jitter = run(g)
            print(
                f"| {os.path.basename(out.rstrip('/'))} | {os.path.basename(g)} | {len(girth)} | "
                f"{pct(girth, 0.5):.4f} | {pct(girth, 0.9):.4f} | {pct(stature, 0.5):.2f} | "
                f"{pct(stature, 0.9):.2f} | {pct(jitter, 0.5):.2f} | {pct(fit_ms, 0.5):.1f} | "
                f"{pct(per, 0.5):.1f} |"
            )


if __name__ == "__main__":
    main()
