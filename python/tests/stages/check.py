"""Test stage (Python): checks every message against the known content and writes the same report
as `troupe-test-check` (`<out>/check-<stage>.json`)."""

import json
import os
import time

import known
from troupe_stage import Contacts, Frame, Input, Meshes, People, Scene, stage

WANT = {
    "frames": ("FRAM", lambda i, m: known.frame_for(i, int(m.info["width"]), int(m.info["height"]))),
    "people": ("PEOP", lambda i, m: known.people_for(i)),
    "meshes": ("MESH", lambda i, m: known.meshes_for(i)),
    "contacts": ("CONT", lambda i, m: known.contacts_for(i)),
    "scene": ("SCEN", lambda i, m: known.scene_for(i)),
}
report = {"frames": [], "intact": {}, "errors": []}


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
