#!/usr/bin/env python3
"""Trains the generate stage's displacement prior (issue 14; Tex2Shape's route) on `troupe synth`
people in loose garments, and exports it to ONNX.

    python3 tools/train_generate.py --make-data DATA        # scenes + inputs/targets (cargo, troupe synth)
    python3 tools/train_generate.py --data DATA --out models/generate [--minutes 90] [--seed 0]
    python3 tools/train_generate.py --data DATA --no-normals --out DIR   # the "w/o N" ablation

The network (`PriorNet`):
- input: one person's 128 x 128 crop as `troupe_generate::prior::person_input` makes it (uint8, 10
  planes: RGB, the person's mask, the others' masks, the person's rendered body normals, its
  rendered regions, other bodies), the same function the stage calls;
- a convolutional encoder to a 16-number code, and a linear decoder to one outward displacement
  per body vertex (12,272 of the `notoes` Anny body), started as the training targets' per-vertex
  median plus their first 16 principal directions (a decoder started at random, or the code
  regressed without the basis, learned nothing but the per-vertex median: measured);
- loss: L1 on the displacement (metres) of every vertex.

The targets (`true_displacement`) are the clothed truth's distance along each true body vertex's
normal. Data: training scenes `troupe synth --category all --count 300 --seed 1414` (train garment
family), validation `--count 30 --seed 1515` (train family); the held-out garment family (`--split
test`) is for the pipeline's report only, never seen here.

Uses a GPU when one is present and does not need one. Seeds are fixed; the time budget stops
training (the best validation epoch is kept).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from training_common import ensure_venv, float16_weights

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / "tools" / ".venv-generate"
REQUIREMENTS = ROOT / "tools" / "requirements-generate.txt"
OPSET = 17
CHANNELS = 10
NORMAL_CHANNELS = (5, 8)  # troupe_generate::prior::NORMAL_CHANNELS
SPLITS = {"train": {"seed": 1414, "count": 300}, "val": {"seed": 1515, "count": 30}}


def make_data(out: Path, keep_scenes: bool) -> None:
    """troupe synth scenes (train garment family), then the network's inputs and targets."""
    subprocess.run(["cargo", "build", "--release", "-p", "troupe-synth", "-p", "troupe-generate",
                    "--bins", "--example", "prior_dataset"], check=True, cwd=ROOT)
    synth = ROOT / "target" / "release" / "troupe-synth"
    dataset = ROOT / "target" / "release" / "examples" / "prior_dataset"
    for split, spec in SPLITS.items():
        scenes = out / split / "scenes"
        if not (scenes / "three_{:05}".format(spec["count"] - 1) / "scene.json").is_file():
            subprocess.run([str(synth), "--category", "all", "--count", str(spec["count"]),
                            "--seed", str(spec["seed"]), "--split", "train", "--out", str(scenes)],
                           check=True, cwd=ROOT)
        subprocess.run([str(dataset), str(scenes), str(out / split), "--seed", str(spec["seed"])],
                       check=True, cwd=ROOT)
        if not keep_scenes and split == "train":
            # inputs.npy and targets.npy hold all that training reads; the validation scenes stay,
            # for scoring the stage through the pipeline (`troupe eval --truth clothed`)
            shutil.rmtree(scenes)


def displacement_basis(y, k: int):
    """The per-vertex median of the training targets and the first `k` principal directions of
    the targets (scaled by their standard deviations): the decoder starts as that basis, so the
    code the encoder regresses is well conditioned from the first step."""
    import numpy as np
    y = np.asarray(y, dtype=np.float64)
    mean = y.mean(axis=0)
    _, _, vt = np.linalg.svd(y - mean, full_matrices=False)
    sd = ((y - mean) @ vt[:k].T).std(axis=0)
    return np.median(y, axis=0).astype(np.float32), (vt[:k] * sd[:, None]).astype(np.float32)


def build_model(median, basis):
    import torch
    from torch import nn

    def block(cin, cout, stride):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True))

    class PriorNet(nn.Module):
        def __init__(self):
            super().__init__()
            k, vertices = basis.shape
            self.encoder = nn.Sequential(
                block(CHANNELS, 24, 2),                        # 64
                block(24, 48, 2),                              # 32
                block(48, 96, 2),                              # 16
                block(96, 128, 2), block(128, 128, 1),         # 8
                block(128, 128, 2),                            # 4
                nn.AdaptiveAvgPool2d(1), nn.Flatten(),
                nn.Linear(128, 64), nn.ReLU(inplace=True), nn.Linear(64, k))
            self.decoder = nn.Linear(k, vertices)
            with torch.no_grad():
                self.decoder.weight.copy_(torch.from_numpy(basis.T.copy()))
                self.decoder.bias.copy_(torch.from_numpy(median))

        def forward(self, crop):
            # crop: uint8 planes as the stage makes them; the scaling lives in the graph
            return self.decoder(self.encoder(crop.float() / 255.0))

    return PriorNet()


def load_split(path: Path, no_normals: bool):
    import numpy as np
    x = np.load(path / "inputs.npy", mmap_mode="r")
    y = np.load(path / "targets.npy")
    index = json.loads((path / "index.json").read_text())
    x = np.array(x)
    if no_normals:
        x[:, NORMAL_CHANNELS[0]:NORMAL_CHANNELS[1]] = 0
    return x, y, index


def evaluate(model, x, y, device, batch=64):
    import numpy as np
    import torch
    model.eval()
    errs = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            xb = torch.from_numpy(x[i:i + batch]).to(device)
            pred = model(xb).clamp(0.0, 0.2).cpu().numpy()
            errs.append(np.abs(pred - y[i:i + batch]).mean(axis=1))
    return np.concatenate(errs)


def export(model, path: Path) -> None:
    import torch

    class Clamped(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, crop):
            return self.net(crop).clamp(0.0, 0.2)

    wrapped = Clamped(model.cpu().eval())
    example = torch.zeros(1, CHANNELS, 128, 128, dtype=torch.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".onnx.tmp")
    torch.onnx.export(wrapped, example, str(tmp), opset_version=OPSET, dynamo=False,
                      input_names=["crop"], output_names=["displacement"],
                      dynamic_axes={"crop": {0: "people"}, "displacement": {0: "people"}})
    os.replace(tmp, path)


def onnx_errors(path: Path, x, y):
    """Per-person L1 of the exported file through ONNX Runtime, if it is installed (the project
    .venv has it); None otherwise."""
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    import numpy as np
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = [s.run(None, {"crop": x[i:i + 32]})[0] for i in range(0, len(x), 32)]
    return np.abs(np.concatenate(out) - y).mean(axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--make-data", type=Path, help="write the scenes, inputs and targets here")
    ap.add_argument("--keep-scenes", action="store_true", help="keep the training scene folders")
    ap.add_argument("--data", type=Path, help="a folder made by --make-data (train/, val/)")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "generate")
    ap.add_argument("--minutes", type=float, default=90.0, help="training time budget")
    ap.add_argument("--epochs", type=int, default=16, help="at most this many epochs")
    ap.add_argument("--code", type=int, default=16, help="size of the code (principal directions)")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-normals", action="store_true",
                    help="zero the rendered-normal planes (the paper's \"w/o N\" ablation)")
    args = ap.parse_args()
    if args.make_data:
        make_data(args.make_data, args.keep_scenes)
        if not args.data:
            return
    if not args.data:
        ap.error("give --data (a folder made by --make-data)")
    ensure_venv(VENV, REQUIREMENTS)
    import numpy as np
    import torch

    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    x_train, y_train, _ = load_split(args.data / "train", args.no_normals)
    x_val, y_val, index_val = load_split(args.data / "val", args.no_normals)
    vertices = y_train.shape[1]
    mean_target = y_train.mean(axis=0)
    median, basis = displacement_basis(y_train, args.code)
    print(f"{len(x_train)} training people, {len(x_val)} validation people, {vertices} vertices, "
          f"device {device}", flush=True)
    loose_val = np.array([r["loose"] for r in index_val])
    baselines = {
        "constant 5 mm": np.abs(0.005 - y_val).mean(axis=1),
        "mean per vertex": np.abs(mean_target[None] - y_val).mean(axis=1),
        "median per vertex": np.abs(median[None] - y_val).mean(axis=1),
    }
    for name, e in baselines.items():
        print(f"validation L1, {name}: {100 * e.mean():.3f} cm (loose {100 * e[loose_val].mean():.3f})",
              flush=True)

    model = build_model(median, basis).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    steps_per_epoch = (len(x_train) + args.batch - 1) // args.batch
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.epochs * steps_per_epoch)
    rng = np.random.default_rng(args.seed)
    y_train_t = torch.from_numpy(y_train)
    best = (float("inf"), -1)
    best_state = None
    history = []
    start = time.time()
    for epoch in range(args.epochs):
        model.train()
        order = rng.permutation(len(x_train))
        total = 0.0
        for b in range(steps_per_epoch):
            idx = np.sort(order[b * args.batch:(b + 1) * args.batch])
            xb = torch.from_numpy(x_train[idx]).to(device)
            # brightness and contrast of the photo planes vary; the masks and renders do not
            gain = torch.from_numpy(rng.uniform(0.7, 1.3, (len(idx), 1, 1, 1)).astype(np.float32)).to(device)
            shift = torch.from_numpy(rng.uniform(-30, 30, (len(idx), 3, 1, 1)).astype(np.float32)).to(device)
            rgb = (xb[:, :3].float() * gain + shift).clamp(0, 255).to(torch.uint8)
            xb = torch.cat([rgb, xb[:, 3:]], dim=1)
            yb = y_train_t[idx].to(device)
            loss = (model(xb) - yb).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
        val = evaluate(model, x_val, y_val, device)
        minutes = (time.time() - start) / 60
        history.append({"epoch": epoch, "train_l1_cm": 100 * total / len(x_train),
                        "val_l1_cm": 100 * float(val.mean()), "minutes": minutes})
        print(f"epoch {epoch}: train L1 {100 * total / len(x_train):.3f} cm, validation "
              f"{100 * val.mean():.3f} cm (loose {100 * val[loose_val].mean():.3f}), "
              f"{minutes:.1f} min", flush=True)
        if val.mean() < best[0]:
            best = (float(val.mean()), epoch)
            best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if minutes > args.minutes:
            print(f"time budget of {args.minutes} min reached", flush=True)
            break
    train_minutes = (time.time() - start) / 60
    model.load_state_dict(best_state)
    val = evaluate(model, x_val, y_val, "cpu" if device == "cpu" else device)

    args.out.mkdir(parents=True, exist_ok=True)
    onnx_path = args.out / "displacement_prior.onnx"
    export(model, onnx_path)
    full = onnx_errors(onnx_path, x_val, y_val)
    float16_weights(onnx_path)
    half = onnx_errors(onnx_path, x_val, y_val)
    change = None if full is None or half is None else float(np.abs(half - full).max())
    digest = hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    report = {
        "data": {split: {"synth": f"troupe synth --category all --count {s['count']} --seed {s['seed']} --split train",
                         "people": int(len(x_train) if split == "train" else len(x_val))}
                 for split, s in SPLITS.items()},
        "seed": args.seed, "no_normals": args.no_normals, "code": args.code, "device": device,
        "epochs_run": len(history), "best_epoch": best[1], "training_minutes": round(train_minutes, 1),
        "validation_l1_cm": round(100 * float(val.mean()), 3),
        "validation_l1_loose_cm": round(100 * float(val[loose_val].mean()), 3),
        "validation_l1_not_loose_cm": round(100 * float(val[~loose_val].mean()), 3),
        "baselines_l1_cm": {k: round(100 * float(e.mean()), 3) for k, e in baselines.items()},
        "float16_largest_change_cm": None if change is None else round(100 * change, 4),
        "sha256": digest, "bytes": onnx_path.stat().st_size, "history": history,
    }
    (args.out / "training.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {onnx_path} ({onnx_path.stat().st_size} bytes, sha256 {digest}); best epoch "
          f"{best[1]}, validation L1 {100 * val.mean():.3f} cm; float16 largest change per person "
          f"{report['float16_largest_change_cm']} cm", flush=True)


if __name__ == "__main__":
    main()
