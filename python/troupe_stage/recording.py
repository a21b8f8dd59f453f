"""A Python stage's handle on the run's Rerun recording: the same application id (`troupe`),
recording id and sink as the Rust stages (`graph/src/recording.rs`), so the viewer shows one
recording. `rerun-sdk` is imported only when the sink is not `off`."""

from __future__ import annotations

import os
import sys
from typing import Any

APPLICATION_ID = "troupe"


class Recorder:
    def __init__(self, sink: dict, recording_id: str, stage: str):
        self.stream: Any = None
        mode = sink.get("mode", "off")
        if mode == "off":
            return
        import rerun as rr

        rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        if mode == "save":
            os.makedirs(sink["dir"], exist_ok=True)
            rec.save(os.path.join(sink["dir"], f"{stage}.rrd"))
        elif mode == "connect":
            rec.connect_grpc(sink["url"])
        else:
            raise ValueError(f"unknown Rerun sink {sink!r}")
        self.stream = rec

    @property
    def enabled(self) -> bool:
        return self.stream is not None

    def set_frame(self, frame_index: int, capture_ns: int) -> None:
        """Puts what is logged next on the `frame` timeline (and `capture_time`, when known)."""
        if self.stream is None:
            return
        self.stream.set_time("frame", sequence=int(frame_index))
        if capture_ns > 0:
            import numpy as np

            self.stream.set_time("capture_time", timestamp=np.datetime64(int(capture_ns), "ns"))
        else:
            self.stream.disable_timeline("capture_time")

    def log(self, path: str, *archetypes: Any) -> None:
        if self.stream is not None:
            try:
                self.stream.log(path, *archetypes)
            except Exception as e:  # logging never stops the data path
                print(f"warning: Rerun log of {path} failed: {e}", file=sys.stderr)

    def log_static(self, path: str, *archetypes: Any) -> None:
        """Like `log`, on every timeline (styles, annotation contexts)."""
        if self.stream is not None:
            try:
                self.stream.log(path, *archetypes, static=True)
            except Exception as e:  # logging never stops the data path
                print(f"warning: Rerun log of {path} failed: {e}", file=sys.stderr)

    def close(self) -> None:
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None
