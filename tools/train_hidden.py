#!/usr/bin/env python3
"""Trains a probe network for people hidden behind others (issue 12: "find everyone"), and measures
on a tuning data set whether it finds the people that preprocess misses. Not a stage yet: nothing
in the pipeline loads its output.

    python3 tools/train_hidden.py --make-data DATA             # troupe synth scenes + crops (cargo)
    python3 tools/train_hidden.py --data DATA --out DIR [--minutes 25] [--seed 0]
    python3 tools/train_hidden.py --probe DATASET --eval EVAL_DIR --model DIR/hidden_probe.pt

The task, as preprocess would pose it: around one person already found (the anchor), given the
keypoints of everyone found, where are the keypoints of a person *not* found? Input: a square crop
centred on the anchor's keypoints (1.6 x their extent) at 128 x 128, RGB plus one plane with a
Gaussian at every found person's keypoint. Output: 17 COCO keypoint heatmaps at 32 x 32 of the
people in the crop that are not among the found (none: all zero).

Training samples: `troupe synth --split train` scenes (seed 2601: close, interacting, three,
single, occluded); every person seen over at least 1,500 pixels is an anchor twice, each time with
every other person found with probability 0.5; targets are the others not found. Validation: seed
2602. The probe (`--probe`) uses what preprocess really found: the export of `troupe eval` on a
data set (`--eval`, the folder `troupe eval --out` wrote, with `eval.json`), anchors are the
exported people, the found plane their exported 2D keypoints, and it counts the missed people it
finds and the people it invents.

Uses a GPU when one is present and does not need one. Seeds are fixed; the time budget stops
training (the best validation epoch is kept).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from training_common import ensure_venv

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / "tools" / ".venv-generate"  # the same pinned packages as train_generate.py
REQUIREMENTS = ROOT / "tools" / "requirements-generate.txt"
SPLITS = {
    "train": {"seed": 2601, "counts": {"close": 700, "interacting": 500, "three": 600,
                                        "single": 250, "occluded": 250}},
    "val": {"seed": 2602, "counts": {"close": 80, "interacting": 60, "three": 80, "single": 30,
                                      "occluded": 30}},
}
CROP = 128
GRID = 32
FLIP = [0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15]  # COCO-17 left <-> right
MIN_ANCHOR_PIXELS = 1500


def synth_split(out: Path, split: str) -> None:
    spec = SPLITS[split]
    synth = ROOT / "target" / "release" / "troupe-synth"
    scenes = out / split / "scenes"
    for category, count in spec["counts"].items():
        if (scenes / f"{category}_{count - 1:05}" / "scene.json").is_file():
            continue
        subprocess.run([str(synth), "--category", category, "--count", str(count), "--seed",
                        str(spec["seed"]), "--split", "train", "--out", str(scenes)], check=True)
    keypoints = out / split / "keypoints.json"
    if not keypoints.is_file():
        subprocess.run([str(ROOT / "target" / "release" / "examples" / "truth_keypoints"),
                        str(scenes), str(keypoints)], check=True)


def crop_window(kp, rng=None):
    """Square window (x0, y0, side) centred on keypoints `kp` (17 x 2), 1.6 x their extent."""
    import numpy as np
    lo, hi = kp.min(axis=0), kp.max(axis=0)
    centre = (lo + hi) / 2
    side = max(1.6 * float((hi - lo).max()), 48.0)
    if rng is not None:
        side *= rng.uniform(0.85, 1.15)
        centre = centre + rng.uniform(-0.08, 0.08, 2) * side
    return float(centre[0] - side / 2), float(centre[1] - side / 2), side


def crop_rgb(image, window):
    from PIL import Image
    x0, y0, side = window
    return image.transform((CROP, CROP), Image.Transform.EXTENT, (x0, y0, x0 + side, y0 + side),
                           Image.Resampling.BILINEAR, fillcolor=(0, 0, 0))


def found_plane(found, window, rng=None):
    """One 128 x 128 plane: a Gaussian (sigma 2.5 px) at every keypoint of every found person."""
    import numpy as np
    x0, y0, side = window
    s = CROP / side
    yy, xx = np.mgrid[0:CROP, 0:CROP].astype(np.float32) + 0.5
    plane = np.zeros((CROP, CROP), np.float32)
    for kp in found:
        for x, y in kp:
            if rng is not None:
                x, y = x + rng.normal(0, 0.02 * side), y + rng.normal(0, 0.02 * side)
            u, v = (x - x0) * s, (y - y0) * s
            if -8 <= u < CROP + 8 and -8 <= v < CROP + 8:
                np.maximum(plane, np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 2.5 ** 2)), out=plane)
    return (plane * 255).round().astype(np.uint8)


def grid_targets(targets, window, max_targets=3):
    """Target keypoints in heatmap cells (max_targets x 17 x 3: x, y, inside)."""
    import numpy as np
    x0, y0, side = window
    s = GRID / side
    out = np.zeros((max_targets, 17, 3), np.float32)
    kept = 0
    for kp in targets:
        g = np.stack([(kp[:, 0] - x0) * s, (kp[:, 1] - y0) * s], axis=1)
        inside = (g[:, 0] >= 0) & (g[:, 0] < GRID) & (g[:, 1] >= 0) & (g[:, 1] < GRID)
        if inside.sum() < 3 or kept == max_targets:
            continue
        out[kept, :, :2] = g
        out[kept, :, 2] = inside
        kept += 1
    return out


def make_samples(out: Path, split: str) -> None:
    import numpy as np
    from PIL import Image
    rng = np.random.default_rng(SPLITS[split]["seed"])
    scenes = out / split / "scenes"
    keypoints = json.loads((out / split / "keypoints.json").read_text())
    inputs, targets, backgrounds, index = [], [], [], []
    for name in sorted(keypoints):
        people = [np.array(p, np.float64)[:, :2] for p in keypoints[name]]
        image = Image.open(scenes / name / "rgb.png").convert("RGB")
        instance = np.array(Image.open(scenes / name / "instance.png"))
        seen = [int((instance == k + 1).sum()) for k in range(len(people))]
        for a in range(len(people)):
            if seen[a] < MIN_ANCHOR_PIXELS:
                continue
            for _ in range(2):
                others = [k for k in range(len(people)) if k != a]
                found = [a] + [k for k in others if rng.random() < 0.5]
                hidden = [k for k in others if k not in found]
                window = crop_window(people[a], rng)
                rgb = np.asarray(crop_rgb(image, window)).transpose(2, 0, 1)
                plane = found_plane([people[k] for k in found], window, rng)
                inputs.append(np.concatenate([rgb, plane[None]], axis=0))
                x0, y0, side = window
                nobody = Image.fromarray(((instance == 0) * 255).astype(np.uint8)).transform(
                    (CROP, CROP), Image.Transform.EXTENT, (x0, y0, x0 + side, y0 + side),
                    Image.Resampling.NEAREST, fillcolor=255)
                backgrounds.append(np.asarray(nobody) > 127)
                targets.append(grid_targets([people[k] for k in hidden], window))
                index.append({"scene": name, "anchor": a, "found": found, "hidden": hidden,
                              "hidden_pixels": [seen[k] for k in hidden]})
    np.save(out / split / "inputs.npy", np.stack(inputs))
    np.save(out / split / "targets.npy", np.stack(targets))
    np.save(out / split / "background.npy", np.packbits(np.stack(backgrounds), axis=-1))
    (out / split / "index.json").write_text(json.dumps(index))
    print(f"{split}: {len(inputs)} samples from {len(keypoints)} scenes", flush=True)


def make_data(out: Path) -> None:
    subprocess.run(["cargo", "build", "--release", "-p", "troupe-synth", "--bins", "--example",
                    "truth_keypoints"], check=True, cwd=ROOT)
    for split in SPLITS:
        synth_split(out, split)
    ensure_venv(VENV, REQUIREMENTS)
    for split in SPLITS:
        make_samples(out, split)


def build_model():
    import torch
    from torch import nn

    def block(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True))

    class HiddenNet(nn.Module):
        """Encoder to 8 x 8 and back up to 32 x 32 with skips; 17 heatmap logits."""

        def __init__(self):
            super().__init__()
            self.d1 = nn.Sequential(block(4, 24, 2), block(24, 24))      # 64
            self.d2 = nn.Sequential(block(24, 48, 2), block(48, 48))     # 32
            self.d3 = nn.Sequential(block(48, 80, 2), block(80, 80))     # 16
            self.d4 = nn.Sequential(block(80, 128, 2), block(128, 128), block(128, 128))  # 8
            self.u3 = block(128 + 80, 80)
            self.u2 = block(80 + 48, 48)
            self.head = nn.Conv2d(48, 17, 1)

        def forward(self, x):
            x = x.float() / 255.0
            a = self.d2(self.d1(x))
            b = self.d3(a)
            c = self.d4(b)
            up = nn.functional.interpolate
            b = self.u3(torch.cat([up(c, scale_factor=2.0), b], 1))
            a = self.u2(torch.cat([up(b, scale_factor=2.0), a], 1))
            return self.head(a)

    return HiddenNet()


def heatmaps(targets, sigma=1.0):
    """Target heatmaps (N x 17 x 32 x 32): per keypoint the max over the target people."""
    import torch
    yy, xx = torch.meshgrid(torch.arange(GRID, dtype=torch.float32) + 0.5,
                            torch.arange(GRID, dtype=torch.float32) + 0.5, indexing="ij")
    x = targets[..., 0][..., None, None]
    y = targets[..., 1][..., None, None]
    g = torch.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2)) * targets[..., 2][..., None, None]
    return g.amax(dim=1)


def clutter(rng, n):
    """n procedural backgrounds (n x 3 x 128 x 128, uint8): noise at several scales in random
    colours, with random boxes and bars, so that the network does not learn `troupe synth`'s
    smooth backgrounds as what is not a person."""
    import numpy as np
    import torch
    out = torch.zeros(n, 3, CROP, CROP)
    for scale in (4, 8, 16, 32, 64):
        cells = CROP // scale
        noise = torch.from_numpy(rng.random((n, 3, cells, cells)).astype(np.float32))
        weight = torch.from_numpy(rng.random((n, 1, 1, 1)).astype(np.float32))
        out += weight * torch.nn.functional.interpolate(noise, size=(CROP, CROP), mode="bilinear",
                                                        align_corners=False)
    lo, hi = out.amin(dim=(1, 2, 3), keepdim=True), out.amax(dim=(1, 2, 3), keepdim=True)
    out = (out - lo) / (hi - lo + 1e-6)
    tint = torch.from_numpy(rng.uniform(0.2, 1.0, (n, 3, 1, 1)).astype(np.float32))
    out = out * tint * 255
    for i in range(n):
        for _ in range(rng.integers(0, 12)):
            x0, y0 = rng.integers(0, CROP, 2)
            w, h = rng.integers(2, 60, 2)
            out[i, :, y0:y0 + h, x0:x0 + w] = torch.from_numpy(rng.uniform(0, 255, (3, 1, 1)).astype(np.float32))
    return out.clamp(0, 255).to(torch.uint8)


def augment(x, t, rng, background=None):
    """Random horizontal flips (keypoints swapped left/right), procedural backgrounds behind the
    people (`background`: the crops' pixels where nobody is) and colour changes of the RGB."""
    import numpy as np
    import torch
    x = x.clone()
    t = t.clone()
    if background is not None:
        swap = torch.from_numpy(rng.random(len(x)) < 0.7)
        if swap.any():
            mask = background[swap][:, None].expand(-1, 3, -1, -1)
            rgb = x[swap, :3]
            rgb[mask] = clutter(rng, int(swap.sum()))[mask]
            x[swap, :3] = rgb
    flip = torch.from_numpy(rng.random(len(x)) < 0.5)
    x[flip] = x[flip].flip(-1)
    t[flip] = t[flip][:, :, FLIP]
    t[flip, :, :, 0] = GRID - t[flip, :, :, 0]
    gain = torch.from_numpy(rng.uniform(0.7, 1.3, (len(x), 1, 1, 1)).astype(np.float32))
    shift = torch.from_numpy(rng.uniform(-30, 30, (len(x), 3, 1, 1)).astype(np.float32))
    x[:, :3] = (x[:, :3].float() * gain + shift).clamp(0, 255).to(torch.uint8)
    return x, t


def loss_of(logits, target):
    import torch
    p = torch.sigmoid(logits)
    return (((p - target) ** 2) * (1 + 20 * target)).mean()


def decode(prob):
    """Per keypoint: (x, y) in cells (3 x 3 centroid around the peak) and the peak value."""
    import numpy as np
    out = np.zeros((17, 3), np.float32)
    for k in range(17):
        h = prob[k]
        j = int(h.argmax())
        y, x = divmod(j, GRID)
        y0, y1, x0, x1 = max(0, y - 1), min(GRID, y + 2), max(0, x - 1), min(GRID, x + 2)
        w = h[y0:y1, x0:x1]
        yy, xx = np.mgrid[y0:y1, x0:x1]
        s = w.sum()
        out[k] = [(xx * w).sum() / s + 0.5, (yy * w).sum() / s + 0.5, h[y, x]]
    return out


def validate(model, x, t, index, device, threshold=0.3, min_keypoints=4):
    """Mean loss; and, per sample, whether the decoded person (keypoints >= threshold, at least
    `min_keypoints`) lies on a target person (median distance <= 15 % of the target's extent)."""
    import numpy as np
    import torch
    model.eval()
    losses, said, right = [], 0, 0
    positives = sum(1 for r in index if r["hidden"])
    with torch.no_grad():
        for i in range(0, len(x), 64):
            xb = torch.from_numpy(x[i:i + 64]).to(device)
            tb = torch.from_numpy(t[i:i + 64]).to(device)
            logits = model(xb)
            losses.append(loss_of(logits, heatmaps(tb)).item() * len(xb))
            prob = torch.sigmoid(logits).cpu().numpy()
            for j in range(len(xb)):
                d = decode(prob[j])
                ok = d[:, 2] >= threshold
                if ok.sum() < min_keypoints:
                    continue
                said += 1
                for person in t[i + j]:
                    if person[:, 2].sum() == 0:
                        continue
                    extent = float(np.ptp(person[:, :2], axis=0).max())
                    dist = np.linalg.norm(d[ok, :2] - person[ok, :2], axis=1)
                    if np.median(dist) <= 0.15 * max(extent, 4.0):
                        right += 1
                        break
    return sum(losses) / len(x), {"said": said, "right": right, "positives": positives,
                                  "samples": len(x)}


def train(args) -> None:
    import numpy as np
    import torch
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    x_train = np.load(args.data / "train" / "inputs.npy")
    t_train = np.load(args.data / "train" / "targets.npy")
    bg_train = np.unpackbits(np.load(args.data / "train" / "background.npy"), axis=-1)[..., :CROP].astype(bool)
    x_val = np.load(args.data / "val" / "inputs.npy")
    t_val = np.load(args.data / "val" / "targets.npy")
    index_val = json.loads((args.data / "val" / "index.json").read_text())
    print(f"{len(x_train)} training samples, {len(x_val)} validation, device {device}", flush=True)
    model = build_model().to(device)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    steps = (len(x_train) + args.batch - 1) // args.batch
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.epochs * steps)
    best, best_state, history = (float("inf"), -1), None, []
    start = time.time()
    for epoch in range(args.epochs):
        model.train()
        order = rng.permutation(len(x_train))
        total = 0.0
        for b in range(steps):
            idx = np.sort(order[b * args.batch:(b + 1) * args.batch])
            xb, tb = augment(torch.from_numpy(x_train[idx]), torch.from_numpy(t_train[idx]), rng,
                             torch.from_numpy(bg_train[idx]))
            loss = loss_of(model(xb.to(device)), heatmaps(tb).to(device))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
        val_loss, val = validate(model, x_val, t_val, index_val, device)
        minutes = (time.time() - start) / 60
        history.append({"epoch": epoch, "train_loss": total / len(x_train), "val_loss": val_loss,
                        **val, "minutes": minutes})
        print(f"epoch {epoch}: train {total / len(x_train):.5f}, validation {val_loss:.5f}, "
              f"said {val['said']} right {val['right']} of {val['positives']} with someone hidden "
              f"({val['samples']} samples), {minutes:.1f} min", flush=True)
        if val_loss < best[0]:
            best = (val_loss, epoch)
            best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if minutes > args.minutes:
            print(f"time budget of {args.minutes} min reached", flush=True)
            break
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(best_state, args.out / "hidden_probe.pt")
    model.load_state_dict(best_state)
    export_onnx(model, args.out / "hidden_probe.onnx")
    (args.out / "training.json").write_text(json.dumps(
        {"seed": args.seed, "device": device, "best_epoch": best[1],
         "minutes": round((time.time() - start) / 60, 1), "history": history}, indent=1) + "\n")
    print(f"best epoch {best[1]} (validation loss {best[0]:.5f}); wrote {args.out}", flush=True)


def export_onnx(model, path: Path) -> None:
    """`crop` (people x 4 x 128 x 128, uint8) -> `heatmaps` (people x 17 x 32 x 32, 0-1), float16
    weights."""
    import torch
    from training_common import float16_weights

    class Probabilities(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, crop):
            return torch.sigmoid(self.net(crop))

    example = torch.zeros(1, 4, CROP, CROP, dtype=torch.uint8)
    tmp = path.with_suffix(".onnx.tmp")
    torch.onnx.export(Probabilities(model.cpu().eval()), example, str(tmp), opset_version=17,
                      dynamo=False, input_names=["crop"], output_names=["heatmaps"],
                      dynamic_axes={"crop": {0: "people"}, "heatmaps": {0: "people"}})
    os.replace(tmp, path)
    float16_weights(path)


def movenet_people(session, image, size=256, min_score=0.15, max_overlap=0.5):
    """MoveNet MultiPose as `troupe_nn::MoveNet::detect` runs it (resize to `size` on the long
    side, pad to 32, rows scored >= min_score, box IoU suppression): per person 17 x 3 (x, y,
    score) in image pixels."""
    import numpy as np
    from PIL import Image
    w, h = image.size
    s = size / max(w, h)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    pw, ph = -(-nw // 32) * 32, -(-nh // 32) * 32
    inp = np.zeros((ph, pw, 3), np.uint8)
    inp[:nh, :nw] = np.asarray(image.resize((nw, nh), Image.Resampling.BILINEAR))
    rows = session.run(None, {session.get_inputs()[0].name: inp[None]})[0][0]
    fx, fy = pw * w / nw, ph * h / nh
    def iou(a, b):
        ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
        iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
        inter = ix * iy
        union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
        return inter / union if union > 0 else 0.0

    people = []
    for r in sorted(rows, key=lambda r: -r[55]):
        if r[55] < min_score:
            continue
        box = np.array([r[52] * fx, r[51] * fy, r[54] * fx, r[53] * fy])
        if any(iou(box, q[1]) > max_overlap for q in people):
            continue
        kp = np.array([[r[3 * k + 1] * fx, r[3 * k] * fy, r[3 * k + 2]] for k in range(17)])
        people.append((kp, box))
    return [kp for kp, _ in people]


def owner_of(kp, instance, n):
    """The truth person (0-based) whose visible pixels hold most of `kp`'s confident keypoints
    (at least 3), or None."""
    import numpy as np
    votes = np.zeros(n + 1, int)
    for x, y, sc in kp:
        if sc < 0.3:
            continue
        xi, yi = int(x), int(y)
        if 0 <= yi < instance.shape[0] and 0 <= xi < instance.shape[1]:
            votes[instance[yi, xi]] += 1
    best = int(np.argmax(votes[1:])) + 1 if n else 0
    return best - 1 if n and votes[best] >= 3 else None


def coherent(px, ok, anchor) -> bool:
    """Whether the confident keypoints `px[ok]` can be one person near `anchor` (17 x 2): an
    extent 0.3-1.6 x the anchor's, a head (nose, eyes, ears) within 30 % of it, and shoulders to
    hips 15-60 % of it where both are there. Scattered peaks on clutter are not."""
    import numpy as np
    extent = float(np.ptp(px[ok], axis=0).max())
    reference = float(np.ptp(anchor, axis=0).max())
    if not 0.3 * reference <= extent <= 1.6 * reference:
        return False
    head = [k for k in range(5) if ok[k]]
    if len(head) >= 2 and float(np.ptp(px[head], axis=0).max()) > 0.3 * extent:
        return False
    if ok[5] and ok[6] and ok[11] and ok[12]:
        torso = float(np.linalg.norm((px[5] + px[6]) / 2 - (px[11] + px[12]) / 2))
        if not 0.15 * extent <= torso <= 0.6 * extent:
            return False
    return True


def probe(args) -> None:
    """The exported people of a `troupe eval` run as anchors and found people; per missed truth
    person, whether the network puts a person on them; per scene, the people it puts on no one
    missed (invented, or someone found again)."""
    import numpy as np
    import torch
    from PIL import Image
    model = build_model()
    model.load_state_dict(torch.load(args.model, map_location="cpu"))
    model.eval()
    report = json.loads((args.eval / "eval.json").read_text())
    export = report["graphs"][0]["exports"][0]
    export_name = export["export"]
    truth_kp = {}
    if args.keypoints:
        truth_kp = json.loads(Path(args.keypoints).read_text())
    hits, missed_total, invented, scenes_run = 0, 0, 0, 0
    session = None
    if args.found == "movenet":
        import onnxruntime as ort
        session = ort.InferenceSession(str(ROOT / "models" / "perception" / "movenet_multipose.onnx"),
                                       providers=["CPUExecutionProvider"])
    for frame, scene in enumerate(export["scenes"]):
        name = scene["name"]
        scene_path = args.probe / name
        image_path = scene_path / "rgb.png" if scene_path.is_dir() else scene_path
        exported = args.eval / "run" / "exports" / export_name / f"frame_{frame:06}" / "scene.json"
        if not exported.is_file():
            continue
        image = Image.open(image_path).convert("RGB")
        missed = scene.get("missed", [])
        truths = [np.array(p, np.float64)[:, :2] for p in truth_kp.get(name, [])]
        if args.found == "movenet":
            rows = movenet_people(session, image)
            found = [kp[:, :2] for kp in rows]
            if scene_path.is_dir():
                instance = np.array(Image.open(scene_path / "instance.png"))
                owners = {owner_of(kp, instance, len(truths)) for kp in rows}
                missed = [k for k in range(len(truths)) if k not in owners]
        else:
            people = json.loads(exported.read_text())["people"]
            found = [np.array(p["body"]["keypoints_2d_px"], np.float64)[:, :2] for p in people
                     if p.get("body", {}).get("keypoints_2d_px")]
        hit = set()
        people_said = []
        drawn = []
        for anchor in found:
            window = crop_window(anchor)
            rgb = np.asarray(crop_rgb(image, window)).transpose(2, 0, 1)
            plane = found_plane(found, window)
            x = torch.from_numpy(np.concatenate([rgb, plane[None]], 0)[None])
            with torch.no_grad():
                prob = torch.sigmoid(model(x))[0].numpy()
            d = decode(prob)
            ok = d[:, 2] >= args.threshold
            if ok.sum() < args.min_keypoints:
                continue
            x0, y0, side = window
            px = np.stack([x0 + d[:, 0] * side / GRID, y0 + d[:, 1] * side / GRID], 1)
            if args.coherent and not coherent(px, ok, anchor):
                continue
            extent = float(np.ptp(px[ok], axis=0).max())
            head = [k for k in range(5) if ok[k]]
            again = [q for q in found + [p for p, _, _ in drawn]
                     if np.median(np.linalg.norm(px[ok] - q[ok], axis=1)) < args.same * max(extent, 1.0)
                     or (head and np.linalg.norm(px[head].mean(0) - q[:5].mean(0))
                         < args.same_head * max(extent, 1.0))]
            if again:
                continue
            on = None
            for k in missed:
                t = truths[k]
                if np.median(np.linalg.norm(px[ok] - t[ok], axis=1)) <= 0.15 * np.ptp(t, axis=0).max():
                    on = k
            people_said.append((on, int(ok.sum()), round(float(d[ok, 2].mean()), 2)))
            drawn.append((px, ok, on))
            if on is None:
                invented += 1
            else:
                hit.add(on)
        hits += len(hit)
        missed_total += len(missed)
        scenes_run += 1
        if args.draw and (missed or people_said):
            from PIL import ImageDraw
            args.draw.mkdir(parents=True, exist_ok=True)
            canvas = image.copy()
            pen = ImageDraw.Draw(canvas)
            for kp in found:
                for x, y in kp:
                    pen.ellipse([x - 3, y - 3, x + 3, y + 3], outline=(255, 255, 255))
            for k in missed:
                if k < len(truths):
                    for x, y in truths[k]:
                        pen.rectangle([x - 2, y - 2, x + 2, y + 2], fill=(0, 255, 255))
            for px, ok, on in drawn:
                colour = (0, 255, 0) if on is not None else (255, 0, 0)
                for (x, y), o in zip(px, ok):
                    if o:
                        pen.ellipse([x - 4, y - 4, x + 4, y + 4], fill=colour)
            canvas.save(args.draw / f"{Path(name).stem}.png")
        if missed or people_said:
            print(f"{name}: missed {missed}, found {len(found)}, network said {people_said}", flush=True)
    print(f"{scenes_run} scenes: found {hits} of the {missed_total} missed; {invented} people on "
          f"no one missed (threshold {args.threshold}, at least {args.min_keypoints} keypoints)",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--make-data", type=Path, help="write the scenes and crops here")
    ap.add_argument("--data", type=Path, help="a folder made by --make-data")
    ap.add_argument("--out", type=Path, help="where the trained weights go")
    ap.add_argument("--minutes", type=float, default=25.0, help="training time budget")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--probe", type=Path, help="a troupe synth data set (or one image) to probe")
    ap.add_argument("--eval", type=Path, help="the `troupe eval --out` folder of that data set")
    ap.add_argument("--keypoints", help="truth_keypoints' JSON of that data set")
    ap.add_argument("--model", type=Path, help="hidden_probe.pt from training")
    ap.add_argument("--draw", type=Path, help="write an overlay per scene with missed or said people here")
    ap.add_argument("--found", choices=["export", "movenet"], default="export",
                    help="the found people: the export's keypoints, or MoveNet's run here")
    ap.add_argument("--same", type=float, default=0.15,
                    help="a person said within this share of its extent of someone found (or said) is dropped")
    ap.add_argument("--same-head", type=float, default=0.0,
                    help="... or whose head is within this share of its extent of someone's head")
    ap.add_argument("--coherent", action=argparse.BooleanOptionalAction, default=True,
                    help="keep only people whose keypoints can be one person (see `coherent`)")
    ap.add_argument("--threshold", type=float, default=0.3)
    ap.add_argument("--min-keypoints", type=int, default=4)
    args = ap.parse_args()
    if args.make_data:
        make_data(args.make_data)
        return
    ensure_venv(VENV, REQUIREMENTS)
    if args.probe:
        if not (args.eval and args.model):
            ap.error("--probe needs --eval and --model")
        if not (args.eval / "eval.json").is_file():
            ap.error(f"{args.eval} has no eval.json: give the folder that `troupe eval --out` wrote")
        if not args.model.is_file():
            ap.error(f"{args.model} does not exist: train one with --data DIR --out DIR")
        probe(args)
    elif args.data and args.out:
        for split in ("train", "val"):
            if not (args.data / split / "inputs.npy").is_file():
                ap.error(f"{args.data / split} has no inputs.npy: make it with --make-data {args.data}")
        train(args)
    else:
        ap.error("give --make-data DIR, --data DIR --out DIR, or --probe DATASET --eval DIR --model FILE")


if __name__ == "__main__":
    main()
