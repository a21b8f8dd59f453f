"""Test stage (Python): sends `count` frames of the Rust test stages' known content on every
connected output, like `troupe-test-emit`."""

import time

import known
from troupe_stage import Contacts, Frame, Meshes, People, Scene, stage


@stage(
    "test-emit-py",
    "test stage (Python): emits frames of known content on every output",
    outputs={"frames": Frame, "people": People, "meshes": Meshes, "contacts": Contacts, "scene": Scene},
    config={"count": 20, "delay_ms": 0, "width": known.FRAME_W, "height": known.FRAME_H},
)
def emit(ctx):
    c = ctx.config
    for i in range(c["count"]):
        if ctx.stopping():
            break
        key = (0, i)
        for output, content in (
            ("frames", lambda: known.frame_for(i, c["width"], c["height"])),
            ("people", lambda: known.people_for(i)),
            ("meshes", lambda: known.meshes_for(i)),
            ("contacts", lambda: known.contacts_for(i)),
            ("scene", lambda: known.scene_for(i)),
        ):
            if ctx.is_connected(output):
                ctx.send(output, content(), key=key, timestamp_ns=i)
        if c["delay_ms"]:
            time.sleep(c["delay_ms"] / 1000)


if __name__ == "__main__":
    emit.run()
