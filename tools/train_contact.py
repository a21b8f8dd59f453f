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
import os
import subprocess
import sys
import time
from pathlib import Path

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
    "train": {"seed": 100, "contact": 3000, "interacting": 800, "three": 600},
    "val": {"seed": 200, "contact": 300, "interacting": 100, "three": 100},
    "test": {"seed": 300, "close": 150, "contact": 150, "interacting": 50, "three": 50},
}


def ensure_venv() -> None:
    """Re-runs this script in tools/.venv-contact, made from the pinned requirements."""
    if Path(sys.prefix).resolve() == VENV.resolve():
        return
    if not (VENV / "bin" / "python").exists():
        print(f"+ python3 -m venv {VENV.relative_to(ROOT)}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run([str(VENV / "bin" / "python"), "-m", "pip", "install", "--quiet",
                        "--disable-pip-version-check", "-r", str(REQUIREMENTS)], check=True)
    os.execv(str(VENV / "bin" / "python"), [str(VENV / "bin" / "python"), *sys.argv])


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


def build_model(size: int):
    import torch
    from torch import nn

    def conv(cin, cout):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, padding=1, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class ContactNet(nn.Module):
        def __init__(self, embed: int = 8, feature: int = 256):
            super().__init__()
            self.size = size
            self.parts = nn.Embedding(REGIONS + 1, embed)
            cin = 3 + 2 * embed + 2 * KEYPOINTS
            # the window is halved first (128 -> 64 px): CPU training time
            self.pool = nn.AvgPool2d(2)
            self.encoder = nn.Sequential(conv(cin, 32), conv(32, 64), conv(64, 96),
                                         conv(96, 128))  # 64 -> 4
            self.feature = nn.Sequential(nn.Flatten(), nn.Linear(128 * (size // 32) ** 2, feature),
                                         nn.ReLU(inplace=True))
            self.contact = nn.Sequential(nn.Linear(2 * feature, 128), nn.ReLU(inplace=True),
                                         nn.Linear(128, 1))
            self.segmentation = nn.Sequential(nn.Linear(feature, 256), nn.ReLU(inplace=True),
                                              nn.Linear(256, 256), nn.ReLU(inplace=True),
                                              nn.Linear(256, REGIONS))
            self.signature = nn.Sequential(nn.Linear(feature + REGIONS, 256), nn.ReLU(inplace=True),
                                           nn.Linear(256, REGIONS * 10))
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

        def path(self, rgb, own_parts, other_parts, own_heat, other_heat):
            x = torch.cat([rgb, own_parts, other_parts, own_heat, other_heat], dim=1)
            return self.feature(self.encoder(x))

        def forward(self, rgb, parts, keypoints):
            # rgb [B, 3, S, S] in 0-1; parts [B, 2, S, S] region + 1 (float); keypoints [B, 2, 17, 3]
            emb = self.parts(parts.long()).permute(0, 1, 4, 2, 3)  # [B, 2, E, S, S]
            emb = torch.stack([self.pool(emb[:, 0]), self.pool(emb[:, 1])], dim=1)
            heat_a = self.heatmaps(keypoints[:, 0])
            heat_b = self.heatmaps(keypoints[:, 1])
            rgb = self.pool(rgb) - 0.5
            fa = self.path(rgb, emb[:, 0], emb[:, 1], heat_a, heat_b)
            fb = self.path(rgb, emb[:, 1], emb[:, 0], heat_b, heat_a)
            contact = self.contact(torch.cat([fa + fb, fa * fb], dim=1))[:, 0]
            seg_a = self.segmentation(fa)
            seg_b = self.segmentation(fb)
            emb_a = self.signature(torch.cat([fa, torch.sigmoid(seg_a)], 1)).view(-1, REGIONS, 10)
            emb_b = self.signature(torch.cat([fb, torch.sigmoid(seg_b)], 1)).view(-1, REGIONS, 10)
            signature = emb_a @ emb_b.transpose(1, 2)
            return contact, torch.stack([seg_a, seg_b], dim=1), signature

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
    ap.add_argument("--minutes", type=float, default=90.0, help="training time budget")
    ap.add_argument("--epochs", type=int, default=40)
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
    ensure_venv()
    import numpy as np
    import torch

    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    train, _, size = load_pairs(args.data / "train" / "pairs")
    val, _, _ = load_pairs(args.data / "val" / "pairs")
    print(f"{len(train['contact'])} training pairs ({int(train['contact'].sum())} touching), "
          f"{len(val['contact'])} validation pairs ({int(val['contact'].sum())} touching), {device}",
          flush=True)
    model = build_model(size).to(device)
    state = args.out / "contact_net.pt"  # the trained weights (not committed: the ONNX file is)
    if args.export_only:
        model.load_state_dict(torch.load(state, map_location=device))
        finish(args, model, val, size, device, start=time.time(), history=[], best=(None, None))
        return
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    steps_per_epoch = (len(train["contact"]) + args.batch - 1) // args.batch
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, epochs=args.epochs,
                                                steps_per_epoch=steps_per_epoch)
    rng = np.random.default_rng(args.seed)
    start = time.time()
    history, best = [], None
    args.out.mkdir(parents=True, exist_ok=True)
    for epoch in range(args.epochs):
        order = rng.permutation(len(train["contact"]))
        total = 0.0
        for s in range(0, len(order), args.batch):
            batch = tensors(train, np.sort(order[s:s + args.batch]), device)
            if rng.random() < 0.5:
                batch = swap(batch)
            rgb, parts, kp, contact, seg, sig = batch
            c, seg_logits, sig_logits = model(rgb, parts, kp)
            loss = balanced_bce(c, contact) + balanced_bce(seg_logits, seg) + balanced_bce(sig_logits, sig)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        scores = evaluate(model, val, device)
        elapsed = (time.time() - start) / 60
        scores.update(epoch=epoch + 1, loss=total / steps_per_epoch, minutes=round(elapsed, 2))
        history.append(scores)
        print(json.dumps(scores), flush=True)
        key = scores["signature_iou"] + scores["segmentation_iou"] + scores["contact_f1"]
        if best is None or key > best[0]:
            best = (key, epoch + 1)
            torch.save(model.state_dict(), state)
        if elapsed > args.minutes:
            print(f"time budget of {args.minutes} min reached after epoch {epoch + 1}", flush=True)
            break
    model.load_state_dict(torch.load(state, map_location=device))
    finish(args, model, val, size, device, start, history, best)


def finish(args, model, val, size, device, start, history, best) -> None:
    """Calibrates on the validation split, scores the test split per category, exports."""
    import numpy as np

    offsets = calibrate(model, val, device)
    print(f"logit offsets (contact, segmentation, signature) from the validation split: {offsets}; "
          f"validation after: {json.dumps(evaluate(model, val, device, offsets))}", flush=True)
    test = {}
    if (args.data / "test" / "pairs" / "layout.json").exists():
        data, index, _ = load_pairs(args.data / "test" / "pairs")
        categories = np.array([r["category"] for r in index])
        for category in sorted(set(categories)) + ["all"]:
            keep = np.flatnonzero(categories == category) if category != "all" else np.arange(len(index))
            test[category] = evaluate(model, {k: v[keep] for k, v in data.items()}, device, offsets)
            print(f"test {category}: {json.dumps(test[category])}", flush=True)
    onnx_path = args.out / "contact_net.onnx"
    export(model, size, onnx_path, offsets)
    digest = hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    (args.out / "training.json").write_text(json.dumps({
        "best_epoch": best[1], "history": history, "offsets": offsets, "test": test,
        "seed": args.seed, "device": device, "minutes": round((time.time() - start) / 60, 2),
        "sha256": digest, "args": {k: str(v) for k, v in vars(args).items()}}, indent=1))
    print(f"wrote {onnx_path} (sha256 {digest}), best epoch {best[1]}", flush=True)


if __name__ == "__main__":
    main()
