"""Test stage (Python): compares two Contacts streams of the same frames byte for byte (the Rust
contact stage's and the Python one's) and writes `<out>/compare-<stage>.json`."""

import json
import os

import numpy as np

from troupe_stage import Contacts, stage

report = {"frames": 0, "identical": 0, "pairs": 0, "touching": 0, "differences": []}


@stage(
    "test-compare-contacts-py",
    "test stage (Python): compares two Contacts inputs byte for byte",
    inputs={"rust": Contacts, "python": Contacts},
)
def compare(ctx, rust, python):
    report["frames"] += 1
    same = all(
        np.asarray(rust.arrays[n]).tobytes() == np.asarray(python.arrays[n]).tobytes()
        for n in ("pairs", "segmentation", "signature")
    )
    if same:
        report["identical"] += 1
    else:
        p, q = rust.signature, python.signature
        where = "pair count" if p.shape != q.shape else f"{int((p != q).sum())} signature entries"
        report["differences"].append(
            f"frame {ctx.key[1]}: {where}; probabilities {rust.pairs['probability'].tolist()} "
            f"vs {python.pairs['probability'].tolist()}"
        )
    report["pairs"] += len(rust.pairs)
    report["touching"] += int((rust.pairs["probability"] >= 0.5).sum())
    path = os.path.join(ctx.out_dir, f"compare-{ctx.stage_id}.json")
    with open(path + ".tmp", "w") as f:
        json.dump(report, f)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    compare.run()
