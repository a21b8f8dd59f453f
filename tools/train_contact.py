#!/usr/bin/env python3
"""Trains the learned contact estimator (issue 13; the paper's f_Contact, f_CS and f_sig) on pairs
written by `stages/contact/examples/evaluate.rs --write-pairs` from `troupe synth` scenes run through
the real preprocess stage, and exports it to ONNX.

    python3 tools/train_contact.py --make-data DATA          # scenes + pairs (troupe synth, preprocess)
    python3 tools/train_contact.py --data DATA --out models/contact [--minutes 90] [--seed 0]

The network (one module, `ContactNet`):
- input: a square window around the pair (`troupe_contact::learned::pair_input`): RGB, each
  person's part mask (region + 1) and each person's 17 keypoints with scores, in window pixels;
  the keypoint heatmaps are rendered inside the network, so Rust and Python cannot disagree on them;
- two paths with shared weights, one per person, each seeing the image, its person's part mask and
  heatmaps first and the other's second (the paper's two-path architecture);
- heads: f_Contact (does the pair touch; from both paths), f_CS (75 region logits per person, from
  its path), f_sig (75 x 10 embeddings per person; the signature is sigmoid(F_a F_b^T));
- loss: balanced binary cross entropy on each head (positives and negatives weigh half each).

Uses a GPU when one is present and does not need one. Seeds are fixed; the time budget stops
training (the best validation epoch is kept).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from training_common import ensure_venv, float16_weights

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / "tools" / ".venv-contact"
REQUIREMENTS = ROOT / "tools" / "requirements-contact.txt"
REGIONS = 75
KEYPOINTS = 17
HEATMAP_SIGMA = 3.0  # window pixels (128 px window)
MIN_KEYPOINT_SCORE = 0.3
OPSET = 17

# the training and validation scenes: the procedural contact category, interacting and three; the
# `close` category (7 authored templates) is held out as the test family, in the test split only
SPLITS = {
    "train": {"seed": 100, "contact": 3200, "interacting": 500, "three": 850},
    "val": {"seed": 200, "contact": 300, "interacting": 100, "three": 100},
    "test": {"seed": 300, "close": 150, "contact": 150, "interacting": 50, "three": 50},
}


def make_data(out: Path) -> None:
    """troupe synth scenes, then the preprocess stage's pairs (cargo release builds)."""
    subprocess.run(["cargo", "build", "--release", "-p", "troupe-synth", "-p", "troupe-contact",
                    "--bins", "--examples"], check=True, cwd=ROOT)
    synth = ROOT / "target" / "release" / "troupe-synth"
    evaluate = ROOT / "target" / "release" / "examples" / "evaluate"
    for split, spec in SPLITS.items():
        scenes = out / split / "scenes"
        for category in [c for c in spec if c != "seed"]:
            subprocess.run([str(synth), "--category", category, "--count", str(spec[category]),
                            "--seed", str(spec["seed"]), "--out", str(scenes)], check=True, cwd=ROOT)
        subprocess.run([str(evaluate), str(scenes), "--bodies", "preprocess", "--write-pairs",
                        str(out / split / "pairs")], check=True, cwd=ROOT)
        if split != "test":
            # the pairs hold all that training reads; the true meshes (~3 MB a scene) are kept
            # for the test split only, which `troupe eval` scores through the pipeline
            for mesh in scenes.glob("*/*.ply"):
                mesh.unlink()


def load_pairs(folder: Path):
    import numpy as np

    layout = json.loads((folder / "layout.json").read_text())
    if layout.get("format") != "troupe-contact-pairs" or layout.get("version") != 1:
        sys.exit(f"{folder}/layout.json: not troupe-contact-pairs version 1")
    sizes = {"u8": 1, "f32": 4}
    fields, offset = {}, 0
    for name, kind, shape in layout["fields"]:
        n = int(np.prod(shape)) * sizes[kind]
        fields[name] = (offset, n, kind, shape)
        offset += n
    raw = np.fromfile(folder / "pairs.bin", dtype=np.uint8)
    if raw.size != offset * layout["count"]:
        sys.exit(f"{folder}/pairs.bin: {raw.size} bytes, expected {layout['count']} records of {offset}")
    raw = raw.reshape(layout["count"], offset)

    def field(name):
        o, n, kind, shape = fields[name]
        a = np.ascontiguousarray(raw[:, o:o + n])
        if kind == "f32":
            a = a.view(np.float32)
        return a.reshape(layout["count"], *shape)

    index = [json.loads(line) for line in (folder / "pairs.jsonl").read_text().splitlines()]
    return {name: field(name) for name in fields}, index, layout["input_size"]


def build_model(size: int, inputs: str = "all"):
    """The network; `inputs` is the input study's choice: `rgb` (the image and each person's
    silhouette, so the two paths know who is who), `rgb+heatmaps`, `rgb+parts` or `all`."""
    import torch
    import torch.nn.functional as F
    from torch import nn

    use_heatmaps = inputs in ("rgb+heatmaps", "all")
    use_parts = inputs in ("rgb+parts", "all")

    def conv(cin, cout):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, padding=1, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class ContactNet(nn.Module):
        def __init__(self, embed: int = 8, feature: int = 256, dense: int = 96, hidden: int = 160):
            super().__init__()
            self.size = size
            self.parts = nn.Embedding(REGIONS + 1, embed)
            # region r's indicator of a part label (label r + 1), for pooling features per region
            self.register_buffer("indicator", torch.eye(REGIONS + 1)[:, 1:], persistent=False)
            cin = 3 + 2 * embed + (2 * KEYPOINTS if use_heatmaps else 0)
            # the window is halved first (128 -> 64 px): CPU training time
            self.pool = nn.AvgPool2d(2)
            self.s32 = conv(cin, 32)
            self.s16 = conv(32, 64)
            self.s8 = conv(64, 96)
            self.s4 = conv(96, 128)
            self.feature = nn.Sequential(nn.Flatten(), nn.Linear(128 * (size // 32) ** 2, feature),
                                         nn.ReLU(inplace=True))
            # a 16 x 16 map of local features with context, pooled under each region's pixels
            self.dense = nn.Sequential(nn.Conv2d(64 + 96 + 128, dense, 1, bias=False),
                                       nn.BatchNorm2d(dense), nn.ReLU(inplace=True))
            self.region_id = nn.Parameter(torch.randn(REGIONS, 32) * 0.1)
            self.region = nn.Sequential(nn.Linear(dense + feature + 32 + 1, hidden),
                                        nn.ReLU(inplace=True), nn.Linear(hidden, hidden),
                                        nn.ReLU(inplace=True))
            self.segmentation = nn.Linear(hidden, 1)
            self.signature = nn.Linear(hidden, 10)
            self.contact = nn.Sequential(nn.Linear(2 * feature, 128), nn.ReLU(inplace=True),
                                         nn.Linear(128, 1))
            # heatmaps on the halved grid: its pixel centres in window pixels
            centres = (torch.arange(size // 2, dtype=torch.float32) + 0.5) * 2.0
            self.register_buffer("centres", centres, persistent=False)

        def heatmaps(self, keypoints):
            # keypoints [B, 17, 3] (x, y, score; window pixels) -> [B, 17, S, S]
            x = keypoints[..., 0:1]
            y = keypoints[..., 1:2]
            seen = (keypoints[..., 2:3] >= MIN_KEYPOINT_SCORE).float()
            gx = torch.exp(-((self.centres - x) ** 2) / (2 * HEATMAP_SIGMA ** 2)) * seen
            gy = torch.exp(-((self.centres - y) ** 2) / (2 * HEATMAP_SIGMA ** 2))
            return gy.unsqueeze(-1) * gx.unsqueeze(-2)

        def path(self, rgb, own_parts, other_parts, own_heat, other_heat, regions):
            """One person's path: its global feature [B, F] and per-region features [B, 75, H]."""
            x = [rgb, own_parts, other_parts] + ([own_heat, other_heat] if use_heatmaps else [])
            x32 = self.s32(torch.cat(x, dim=1))
            x16 = self.s16(x32)
            x8 = self.s8(x16)
            x4 = self.s4(x8)
            g = self.feature(x4)
            d = self.dense(torch.cat([x16, F.interpolate(x8, scale_factor=2.0),
                                      F.interpolate(x4, scale_factor=4.0)], dim=1))
            # regions [B, 75, 16, 16]: the share of each cell that shows the region
            area = regions.sum(dim=(2, 3))
            pooled = torch.einsum("brhw,bdhw->brd", regions, d) / (area.unsqueeze(-1) + 1e-3)
            b = g.shape[0]
            h = torch.cat([pooled, g.unsqueeze(1).expand(b, REGIONS, g.shape[1]),
                           self.region_id.unsqueeze(0).expand(b, REGIONS, 32),
                           torch.log1p(area).unsqueeze(-1)], dim=2)
            return g, self.region(h)

        def region_maps(self, labels):
            # labels [B, S, S] (region + 1) -> [B, 75, 16, 16]
            small = labels[:, ::2, ::2]
            if use_parts:
                onehot = self.indicator[small]  # [B, S/2, S/2, 75]
            else:  # the silhouette under every region
                onehot = (small > 0).float().unsqueeze(-1).expand(*small.shape, REGIONS)
            return F.avg_pool2d(onehot.permute(0, 3, 1, 2), 4)

        def forward(self, rgb, parts, keypoints):
            # rgb [B, 3, S, S] in 0-1; parts [B, 2, S, S] region + 1 (float); keypoints [B, 2, 17, 3]
            labels = parts.long()
            # without part masks, the embedding sees each person's silhouette only
            emb = self.parts(labels if use_parts else labels.clamp(max=1))
            emb = emb.permute(0, 1, 4, 2, 3)  # [B, 2, E, S, S]
            emb_a, emb_b = self.pool(emb[:, 0]), self.pool(emb[:, 1])
            heat_a = self.heatmaps(keypoints[:, 0]) if use_heatmaps else None
            heat_b = self.heatmaps(keypoints[:, 1]) if use_heatmaps else None
            reg_a, reg_b = self.region_maps(labels[:, 0]), self.region_maps(labels[:, 1])
            rgb = self.pool(rgb) - 0.5
            fa, ha = self.path(rgb, emb_a, emb_b, heat_a, heat_b, reg_a)
            fb, hb = self.path(rgb, emb_b, emb_a, heat_b, heat_a, reg_b)
            contact = self.contact(torch.cat([fa + fb, fa * fb], dim=1))[:, 0]
            seg = torch.stack([self.segmentation(ha)[..., 0], self.segmentation(hb)[..., 0]], dim=1)
            signature = self.signature(ha) @ self.signature(hb).transpose(1, 2)
            return contact, seg, signature

    return ContactNet()


def balanced_bce(logits, target):
    import torch
    import torch.nn.functional as F

    pos = target.sum()
    neg = target.numel() - pos
    w_pos = 0.5 / pos.clamp(min=1.0)
    w_neg = 0.5 / neg.clamp(min=1.0)
    weight = torch.where(target > 0.5, w_pos, w_neg)
    return (F.binary_cross_entropy_with_logits(logits, target, reduction="none") * weight).sum()


def tensors(data, idx, device):
    import torch

    rgb = torch.from_numpy(data["rgb"][idx]).to(device).permute(0, 3, 1, 2).float() / 255.0
    parts = torch.from_numpy(data["parts"][idx]).to(device).float()
    kp = torch.from_numpy(data["keypoints"][idx]).to(device)
    contact = torch.from_numpy(data["contact"][idx][:, 0]).to(device).float()
    seg = torch.from_numpy(data["segmentation"][idx]).to(device).float()
    sig = torch.from_numpy(data["signature"][idx]).to(device).float()
    return rgb, parts, kp, contact, seg, sig


def swap(batch):
    """The same pairs with the two people exchanged."""
    rgb, parts, kp, contact, seg, sig = batch
    return rgb, parts.flip(1), kp.flip(1), contact, seg.flip(1), sig.transpose(1, 2)


def iou(pred, truth):
    inter = (pred & truth).sum()
    union = (pred | truth).sum()
    return 1.0 if union == 0 else float(inter) / float(union)


def logits(model, data, device, batch=64):
    """The three heads' logits on every pair of `data`."""
    import numpy as np
    import torch

    model.eval()
    out = {"contact": [], "seg": [], "sig": []}
    with torch.no_grad():
        for s in range(0, len(data["contact"]), batch):
            idx = np.arange(s, min(s + batch, len(data["contact"])))
            rgb, parts, kp, *_ = tensors(data, idx, device)
            c, seg, sig = model(rgb, parts, kp)
            out["contact"].append(c.cpu().numpy())
            out["seg"].append(seg.cpu().numpy())
            out["sig"].append(sig.cpu().numpy())
    model.train()
    return {k: np.concatenate(v) for k, v in out.items()}


def evaluate(model, data, device, offsets=(0.0, 0.0, 0.0), raw=None):
    """Contact F1 over all pairs; mean signature and segmentation IoU over touching pairs; a head
    says yes where its logit is above its offset (probability above 0.5 after calibration)."""
    import numpy as np

    raw = raw if raw is not None else logits(model, data, device)
    c = raw["contact"] > offsets[0]
    seg = raw["seg"] > offsets[1]
    sig = raw["sig"] > offsets[2]
    truth_c = data["contact"][:, 0] > 0
    tp = int((c & truth_c).sum())
    precision = tp / max(int(c.sum()), 1)
    recall = tp / max(int(truth_c.sum()), 1)
    f1 = 0.0 if tp == 0 else 2 * precision * recall / (precision + recall)
    touching = np.flatnonzero(truth_c)
    seg_iou = float(np.mean([iou(seg[i], data["segmentation"][i] > 0) for i in touching])) if len(touching) else 0.0
    sig_iou = float(np.mean([iou(sig[i], data["signature"][i] > 0) for i in touching])) if len(touching) else 0.0
    not_touching = np.flatnonzero(~truth_c)
    false = float(c[not_touching].mean()) if len(not_touching) else 0.0
    return {"contact_f1": f1, "contact_precision": precision, "contact_recall": recall,
            "false_contact_share": false, "segmentation_iou": seg_iou, "signature_iou": sig_iou,
            "pairs": int(len(truth_c)), "touching": int(len(touching))}


def calibrate(model, data, device):
    """Logit offsets, one per head, chosen on `data` (the validation split): the balanced loss
    weighs the rare positives as much as all negatives, so its 0.5 says yes too often; the offset
    that maximises contact F1 (contact) or the mean IoU over touching pairs (segmentation,
    signature) moves each head's 0.5 there."""
    import numpy as np

    raw = logits(model, data, device)
    grid = np.arange(-2.0, 12.01, 0.25)
    best = [0.0, 0.0, 0.0]
    for head, key in ((0, "contact_f1"), (1, "segmentation_iou"), (2, "signature_iou")):
        scores = []
        for t in grid:
            offsets = list(best)
            offsets[head] = float(t)
            scores.append(evaluate(model, data, device, offsets, raw)[key])
        best[head] = float(grid[int(np.argmax(scores))])
    return best


def export(model, size: int, path: Path, offsets=(0.0, 0.0, 0.0)) -> None:
    import torch

    class Probabilities(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, rgb, parts, keypoints):
            c, seg, sig = self.net(rgb, parts, keypoints)
            return (torch.sigmoid(c - offsets[0]), torch.sigmoid(seg - offsets[1]),
                    torch.sigmoid(sig - offsets[2]))

    wrapped = Probabilities(model.cpu().eval())
    example = (torch.zeros(1, 3, size, size), torch.zeros(1, 2, size, size),
               torch.zeros(1, 2, KEYPOINTS, 3))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".onnx.tmp")
    torch.onnx.export(wrapped, example, str(tmp), opset_version=OPSET, dynamo=False,
                      input_names=["rgb", "parts", "keypoints"],
                      output_names=["contact", "segmentation", "signature"],
                      dynamic_axes={n: {0: "pairs"} for n in
                                    ["rgb", "parts", "keypoints", "contact", "segmentation", "signature"]})
    os.replace(tmp, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--make-data", type=Path, help="write the scenes and pairs into this folder")
    ap.add_argument("--data", type=Path, help="a folder made by --make-data (train/pairs, val/pairs)")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "contact")
    ap.add_argument("--minutes", type=float, default=80.0,
                    help="training time budget (calibration and export take a few minutes more)")
    ap.add_argument("--epochs", type=int, default=40, help="at most this many epochs")
    ap.add_argument("--inputs", default="all", choices=["rgb", "rgb+heatmaps", "rgb+parts", "all"],
                    help="the input study: what the network sees besides the image")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--export-only", action="store_true",
                    help="no training: calibrate, score and export OUT/contact_net.pt again")
    args = ap.parse_args()
    if args.make_data:
        make_data(args.make_data)
        return
    if not args.data:
        ap.error("--data DATA (made by --make-data DATA) or --make-data DATA")
    ensure_venv(VENV, REQUIREMENTS)
    import numpy as np
    import torch

    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    train, _, size = load_pairs(args.data / "train" / "pairs")
    args.training_pairs = len(train["contact"])
    val, _, _ = load_pairs(args.data / "val" / "pairs")
    print(f"{len(train['contact'])} training pairs ({int(train['contact'].sum())} touching), "
          f"{len(val['contact'])} validation pairs ({int(val['contact'].sum())} touching), {device}",
          flush=True)
    model = build_model(size, args.inputs).to(device)
    state = args.out / "contact_net.pt"  # the trained weights (not committed: the ONNX file is)
    if args.export_only:
        model.load_state_dict(torch.load(state, map_location=device))
        previous = args.out / "training.json"
        record = json.loads(previous.read_text()) if previous.exists() else {}
        finish(args, model, val, size, device, start=time.time(),
               history=record.get("history", []), best=(None, record.get("best_epoch")))
        return
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    steps_per_epoch = (len(train["contact"]) + args.batch - 1) // args.batch
    # warm-up, then a cosine decay to the planned end: the epoch count that fits the time budget,
    # planned again after every epoch from the time the epochs took
    planned = args.epochs
    rng = np.random.default_rng(args.seed)
    start = time.time()
    history, best = [], None
    args.out.mkdir(parents=True, exist_ok=True)
    epoch = 0
    while epoch < planned:
        order = rng.permutation(len(train["contact"]))
        total = 0.0
        for k, s in enumerate(range(0, len(order), args.batch)):
            progress = (epoch * steps_per_epoch + k) / (planned * steps_per_epoch)
            warm = min(1.0, (epoch * steps_per_epoch + k + 1) / steps_per_epoch)
            for group in opt.param_groups:
                group["lr"] = args.lr * warm * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))
            batch = tensors(train, np.sort(order[s:s + args.batch]), device)
            if rng.random() < 0.5:
                batch = swap(batch)
            rgb, parts, kp, contact, seg, sig = batch
            c, seg_logits, sig_logits = model(rgb, parts, kp)
            # the regions are learned on touching pairs only: elsewhere there is nothing to segment
            touching = contact > 0.5
            loss = balanced_bce(c, contact)
            if bool(touching.any()):
                loss = loss + balanced_bce(seg_logits[touching], seg[touching]) \
                    + balanced_bce(sig_logits[touching], sig[touching])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach())
        scores = evaluate(model, val, device)
        elapsed = (time.time() - start) / 60
        epoch += 1
        planned = max(epoch, min(args.epochs, int(args.minutes / (elapsed / epoch))))
        scores.update(epoch=epoch, planned_epochs=planned, loss=total / steps_per_epoch,
                      minutes=round(elapsed, 2))
        history.append(scores)
        print(json.dumps(scores), flush=True)
        key = scores["signature_iou"] + scores["segmentation_iou"] + scores["contact_f1"]
        if best is None or key > best[0]:
            best = (key, epoch)
            torch.save(model.state_dict(), state)
    model.load_state_dict(torch.load(state, map_location=device))
    finish(args, model, val, size, device, start, history, best)


def finish(args, model, val, size, device, start, history, best) -> None:
    """Calibrates on the validation split, scores the test split per category, exports."""
    import numpy as np

    offsets = calibrate(model, val, device)
    print(f"logit offsets (contact, segmentation, signature) from the validation split: {offsets}; "
          f"validation after: {json.dumps(evaluate(model, val, device, offsets))}", flush=True)
    test, subsets = {}, {}
    if (args.data / "test" / "pairs" / "layout.json").exists():
        data, index, _ = load_pairs(args.data / "test" / "pairs")
        categories = np.array([r["category"] for r in index])
        for category in sorted(set(categories)) + ["all"]:
            keep = np.flatnonzero(categories == category) if category != "all" else np.arange(len(index))
            subsets[category] = {k: v[keep] for k, v in data.items()}
            test[category] = evaluate(model, subsets[category], device, offsets)
            print(f"test {category}: {json.dumps(test[category])}", flush=True)
    # float16 weights where every test figure stays within 0.005 of float32's (computation
    # stays float32: the weights are cast back when the model loads)
    rounded = build_model(size, args.inputs).to(device)
    rounded.load_state_dict({k: v.half().float() if v.is_floating_point() and v.numel() >= 256 else v
                             for k, v in model.state_dict().items()})
    worst = 0.0
    for category, scores in test.items():
        again = evaluate(rounded, subsets[category], device, offsets)
        for key in ("contact_f1", "false_contact_share", "segmentation_iou", "signature_iou"):
            worst = max(worst, abs(again[key] - scores[key]))
    half_ok = worst <= 0.005
    print(f"float16 weights: largest change of a test figure {worst:.4f} -> "
          f"{'float16' if half_ok else 'float32'}", flush=True)
    onnx_path = args.out / "contact_net.onnx"
    export(model, size, onnx_path, offsets)
    if half_ok:
        float16_weights(onnx_path)
    digest = hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    minutes = round((time.time() - start) / 60, 2)
    record = {"best_epoch": best[1], "history": history, "offsets": offsets, "test": test,
              "seed": args.seed, "device": device, "minutes": minutes, "inputs": args.inputs,
              "weights": "float16" if half_ok else "float32", "float16_largest_change": worst,
              "sha256": digest, "bytes": onnx_path.stat().st_size,
              "training_pairs": args.training_pairs,
              # paths as given, without the machine's folders (the data lives outside the repository)
              "args": {k: (v.name if isinstance(v, Path) else str(v)) for k, v in vars(args).items()}}
    (args.out / "training.json").write_text(json.dumps(record, indent=1))
    if history:
        plot_curve(history, args.out / "training_curve.png")
        write_readme(args.out / "README.md", record)
    print(f"wrote {onnx_path} (sha256 {digest}), best epoch {best[1]}", flush=True)


README_MARKER = "<!-- written by tools/train_contact.py above this line; kept below it -->"


def write_readme(path: Path, r: dict) -> None:
    """models/contact/README.md from the training record; the hand-written part below
    README_MARKER is kept."""
    kept = ""
    if path.exists() and README_MARKER in path.read_text():
        kept = path.read_text().split(README_MARKER, 1)[1]
    rows = []
    for category, s in r["test"].items():
        rows.append(f"| {category} | {s['pairs']} | {s['touching']} | {s['contact_f1']:.3f} | "
                    f"{100 * s['false_contact_share']:.1f} % | {s['segmentation_iou']:.3f} | "
                    f"{s['signature_iou']:.3f} |")
    last = r["history"][-1]
    text = f"""# Contact estimation network (`contact_net.onnx`)

The learned contact estimator of `troupe-contact` (`method = "learned"`; issue 13): the paper's
f_Contact, f_CS and f_sig in one network (`ContactNet` in `tools/train_contact.py`; input, network and
stage in `stages/contact/README.md`). Inputs `rgb` (pairs x 3 x 128 x 128, 0-1), `parts` (pairs x 2 x
128 x 128, region + 1) and `keypoints` (pairs x 2 x 17 x 3, window pixels); outputs the probabilities
`contact` (pairs), `segmentation` (pairs x 2 x 75) and `signature` (pairs x 75 x 75).

- File: `contact_net.onnx`, {r['bytes']:,} bytes, {r['weights']} weights (largest change of a test
  figure with float16 weights: {r['float16_largest_change']:.4f}), opset {OPSET}.
- sha256: `{r['sha256']}`
- Made by (from the repository root; the data stays out of git):
  ```
  python3 tools/train_contact.py --make-data DATA
  python3 tools/train_contact.py --data DATA --minutes {float(r['args']['minutes']):g} --seed {r['seed']} --inputs {r['inputs']}
  ```
- Data: `troupe synth` seeds 100 (train: {', '.join(f'{v} {k}' for k, v in SPLITS['train'].items() if k != 'seed')}),
  200 (validation), 300 (test: the 7 authored `close` templates, held out of training and
  validation, plus {', '.join(f'{v} {k}' for k, v in SPLITS['test'].items() if k not in ('seed', 'close'))}),
  each scene run through the real preprocess stage; {r['training_pairs']:,} training pairs.
- Training: seed {r['seed']}, {r['device']}, {r['minutes']} min in all (training, calibration,
  test and export); {last['epoch']} epochs, the best validation epoch ({r['best_epoch']}) kept;
  logit offsets (contact, segmentation, signature) calibrated on the validation split and baked
  into the file: {r['offsets']}.
- Training curve: `training_curve.png` (loss; validation contact F1, IoUs and false contacts at
  logit offset 0 per epoch). Every figure of the run, per epoch: `training.json`.

Test split (seed 300, pairs as preprocess finds them; IoUs are means over touching pairs; a head
says yes at probability 0.5):

| category | pairs | touching | contact F1 | false contacts | segmentation IoU | signature IoU |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

## Licences of the inputs
- The trained weights: made here, Apache-2.0 like Troupe.
- Bodies: Anny (`models/body/README.md`: Apache-2.0 code, CC0 MakeHuman assets); clothes and hair
  on the synthetic people: CC0 MakeHuman assets (`assets/makehuman/LICENSE.txt`).
- Poses: the pose prior fitted on the CMU Graphics Lab Motion Capture Database
  (`models/prior/README.md` gives its terms) and the 7 authored templates of `troupe synth`.
- The preprocess outputs in the training pairs come from MoveNet, BlazePose and selfie
  segmentation (Apache-2.0, `models/perception/`).
- PyTorch (BSD-3-Clause) and the packages of `tools/requirements-contact.txt` are used to train;
  none of their weights are in the file.
{README_MARKER}"""
    path.write_text(text + kept)


def plot_curve(history, path: Path) -> None:
    """The training loss and the validation figures per epoch."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    a.plot(epochs, [h["loss"] for h in history], "o-")
    a.set_xlabel("epoch")
    a.set_ylabel("training loss (balanced BCE, 3 heads)")
    for key, label in (("contact_f1", "contact F1"), ("segmentation_iou", "segmentation IoU"),
                       ("signature_iou", "signature IoU"), ("false_contact_share", "false contacts")):
        b.plot(epochs, [h[key] for h in history], "o-", label=label)
    b.set_xlabel("epoch")
    b.set_ylabel("validation (seed 200, logit offset 0)")
    b.set_ylim(0, 1)
    b.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=90)
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
