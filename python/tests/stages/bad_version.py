"""Test stage (Python): an emitter built against a stale copy of the schemas, sending Frame with
another version number; the Rust reader must refuse it with its version error."""

import dataclasses

import known
from troupe_stage import Frame, stage


@stage("test-bad-version-py", "test stage (Python): Frame with a wrong schema version",
       outputs={"frames": Frame}, config={"count": 3, "version": 9})
def emit(ctx):
    schema, senders = ctx._outputs["frames"]
    ctx._outputs["frames"] = (dataclasses.replace(schema, version=ctx.config["version"]), senders)
    for i in range(ctx.config["count"]):
        ctx.send("frames", known.frame_for(i), key=(0, i), timestamp_ns=i)


if __name__ == "__main__":
    emit.run()
