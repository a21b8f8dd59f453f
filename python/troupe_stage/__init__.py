"""Troupe stages in Python: a decorated function from input messages to output messages, speaking
the same protocol over the same iceoryx2 shared memory as the Rust stages (`python/README.md`).

```python
from troupe_stage import Frame, stage

@stage("relay", "forwards frames", inputs={"frames": Frame}, outputs={"frames": Frame})
def relay(ctx, frames):
    return {"frames": frames}

if __name__ == "__main__":
    relay.run()
```
"""

from .messages import Message, decode
from .runtime import Context, Input, Loaned, StageProgram, stage, stop_requested
from .wire import (
    RECORDS,
    REGION_COUNT,
    SCHEMAS,
    Contacts,
    Frame,
    Meshes,
    People,
    ReadError,
    Scene,
    Schema,
)

__all__ = [
    "Contacts",
    "Context",
    "Frame",
    "Input",
    "Loaned",
    "Message",
    "Meshes",
    "People",
    "RECORDS",
    "REGION_COUNT",
    "ReadError",
    "SCHEMAS",
    "Scene",
    "Schema",
    "StageProgram",
    "decode",
    "stage",
    "stop_requested",
]
