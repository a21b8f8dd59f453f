"""Test stage (Python): passes every message it gets on, each schema on its own port, rebuilt from
its numpy arrays (decoded from the shared memory, written into a fresh loan)."""

import os

from troupe_stage import Contacts, Frame, Input, Meshes, People, Scene, stage

SCHEMAS = {"frames": Frame, "people": People, "meshes": Meshes, "contacts": Contacts, "scene": Scene}


@stage(
    "test-relay-py",
    "test stage (Python): forwards every message",
    inputs={n: Input(s, required=(n == "frames")) for n, s in SCHEMAS.items()},
    outputs=SCHEMAS,
    config={"fail_at": -1},
)
def relay(ctx, **messages):
    pid = os.path.join(ctx.out_dir, "pids", f"{ctx.stage_id}.pid")
    if not os.path.exists(pid):  # as the Rust test stages do, so tests can find and signal it
        os.makedirs(os.path.dirname(pid), exist_ok=True)
        with open(pid, "w") as f:
            f.write(str(os.getpid()))
    if ctx.key[1] == ctx.config["fail_at"]:
        raise ValueError(f"failing on purpose at frame {ctx.key[1]}")
    return {n: m for n, m in messages.items() if m is not None and ctx.is_connected(n)}


if __name__ == "__main__":
    relay.run()
