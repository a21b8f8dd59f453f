"""Test stage (Python): checks every message against the known content and writes the same report
as `troupe-test-check` (`<out>/check-<stage>.json`); an array that the reader copied instead of
viewing the shared memory in place is reported as an error too."""

import ctypes
import json
import os
import time

import known
import numpy as np
from troupe_stage import Contacts, Frame, Input, Meshes, People, Scene, stage

WANT = {
    "frames": ("FRAM", lambda i, m: known.frame_for(i, int(m.info["width"]), int(m.info["height"]))),
    "people": ("PEOP", lambda i, m: known.people_for(i)),
    "meshes": ("MESH", lambda i, m: known.meshes_for(i)),
    "contacts": ("CONT", lambda i, m: known.contacts_for(i)),
    "scene": ("SCEN", lambda i, m: known.scene_for(i)),
}
report = {"frames": [], "intact": {}, "errors": []}


def copied(message) -> list[str]:
    """The message's arrays that are not views of the shared memory: each non-empty numpy array
    must lie inside the ctypes buffer at the sample's payload address that it was made over."""
    out = []
    for name, a in message.arrays.items():
        if not isinstance(a, np.ndarray) or a.size == 0:
            continue
        root = a
        while isinstance(root, np.ndarray) and root.base is not None:
            root = root.base
        start = a.__array_interface__["data"][0]
        if isinstance(root, ctypes.Array):
            lo = ctypes.addressof(root)
            if lo <= start and start + a.nbytes <= lo + ctypes.sizeof(root):
                continue
        out.append(name)
    return out


@stage(
    "test-check-py",
    "test stage (Python): verifies known content and reports what arrived",
    inputs={
        "frames": Frame,
        "people": Input(People, required=False),
        "meshes": Input(Meshes, required=False),
        "contacts": Input(Contacts, required=False),
        "scene": Input(Scene, required=False),
    },
    config={"delay_ms": 0},
)
def check(ctx, **messages):
    i = ctx.key[1]
    report["frames"].append(i)
    for name, message in messages.items():
        if message is None:
            continue
        for array in copied(message):
            report["errors"].append(f"{name} of frame {i}: `{array}` is a copy, not a view")
        schema, want = WANT[name]
        if known.same(message, want(i, message)):
            report["intact"][schema] = report["intact"].get(schema, 0) + 1
        else:
            report["errors"].append(f"{name} of frame {i} differ")
    if ctx.config["delay_ms"]:
        time.sleep(ctx.config["delay_ms"] / 1000)
    path = os.path.join(ctx.out_dir, f"check-{ctx.stage_id}.json")
    with open(path + ".tmp", "w") as f:
        json.dump(report, f)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    check.run()
