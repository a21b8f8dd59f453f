"""Messages as numpy arrays over the received sample, shaped and checked as Rust's `Decode` does.

Shapes (n people, k keypoints, v vertices, t triangles, p pairs, R = 75 regions):
- Frame: `info` (a FrameInfo record), `pixels` (height, width, 3) uint8, `name` str.
- People: `info`, `persons` (n,) PersonRecord, `keypoints_2d` (n, k2, 3), `keypoints_3d` (n, k3, 4),
  `bone_rotations` (n, bones, 3), `masks` / `part_masks` (n, h, w) uint8 or (0,) when absent,
  `heatmaps` (n, k2, hs, hs), `crops` (n, cs, cs, 3).
- Meshes: `meshes` (m,) MeshRecord, `positions` (v, 3) f32, `triangles` (t, 3) u32,
  `vertex_labels` (v,) u16 or (0,), `vertex_colors` (v, 4) u8 or (0, 4).
- Contacts: `pairs` (p,) PairRecord, `segmentation` (p, 2, R), `signature` (p, R, R).
- Scene: `info` (SceneInfo), `persons`, `bone_rotations` (n, bones, 3), and Meshes' five arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import wire
from .wire import REGION_COUNT, ReadError, Schema


class Message:
    """A received message: its header (`stream_id`, `frame_index`, `timestamp_ns`, ...) and its
    arrays as attributes. The arrays are read-only views of shared memory, valid while the handler
    runs; copy what must outlive it (`np.array(msg.positions)`)."""

    def __init__(self, schema: Schema, header: Any, arrays: dict[str, Any]):
        self.schema = schema
        self.header = header
        self.arrays = arrays

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["arrays"][name]
        except KeyError:
            raise AttributeError(
                f"a {self.__dict__['schema'].title} message has no `{name}`; it has "
                f"{sorted(self.__dict__['arrays'])}"
            ) from None

    @property
    def key(self) -> tuple[int, int]:
        return (self.header.stream_id, self.header.frame_index)

    def mesh(self, i: int) -> dict[str, np.ndarray]:
        """Meshes and Scene: mesh `i`'s record and slices."""
        r = self.meshes[i]
        v = slice(int(r["vertex_start"]), int(r["vertex_start"] + r["vertex_count"]))
        t = slice(int(r["triangle_start"]), int(r["triangle_start"] + r["triangle_count"]))
        labels = self.vertex_labels
        colors = self.vertex_colors
        return {
            "record": r,
            "positions": self.positions[v],
            "triangles": self.triangles[t],
            "vertex_labels": labels[v] if len(labels) else None,
            "vertex_colors": colors[v] if len(colors) else None,
        }


def _exact(schema: Schema, name: str, a: np.ndarray, n: int) -> None:
    if len(a) != n:
        raise wire.truncated(schema.name, f"array `{name}` has {len(a)} elements, expected {n}")


def _record(schema: Schema, name: str, a: np.ndarray) -> Any:
    _exact(schema, name, a, 1)
    return a[0]


def _meshes(schema: Schema, a: dict[str, np.ndarray]) -> dict[str, Any]:
    meshes = a["meshes"]
    positions, triangles = a["positions"], a["triangles"]
    for name, per in (("positions", 3), ("triangles", 3), ("vertex_colors", 4)):
        if len(a[name]) % per:
            raise wire.malformed(
                schema.name, f"array `{name}` has {len(a[name])} elements, not a multiple of {per}"
            )
    positions = positions.reshape(-1, 3)
    triangles = triangles.reshape(-1, 3)
    labels = a["vertex_labels"]
    colors = a["vertex_colors"].reshape(-1, 4)
    for name, arr in (("vertex_labels", labels), ("vertex_colors", colors)):
        if len(arr):
            _exact(schema, name, arr, len(positions))
    for i, m in enumerate(meshes):
        v_end = int(m["vertex_start"]) + int(m["vertex_count"])
        t_end = int(m["triangle_start"]) + int(m["triangle_count"])
        if v_end > len(positions) or t_end > len(triangles):
            raise wire.truncated(
                schema.name, f"mesh {i} reaches past the vertex or triangle arrays"
            )
        tris = triangles[int(m["triangle_start"]) : t_end]
        if tris.size and int(tris.max()) >= int(m["vertex_count"]):
            bad = int(tris.reshape(-1)[np.argmax(tris.reshape(-1) >= m["vertex_count"])])
            raise wire.malformed(
                schema.name,
                f"mesh {i} has a triangle index {bad} >= its {int(m['vertex_count'])} vertices",
            )
    return {
        "meshes": meshes,
        "positions": positions,
        "triangles": triangles,
        "vertex_labels": labels,
        "vertex_colors": colors,
    }


def _count(schema: Schema, name: str, sizes: list[int]) -> int:
    n = 1
    for s in sizes:
        n *= int(s)
    if n >= 1 << 64:
        raise wire.malformed(
            schema.name, f"array `{name}`: its sizes {sizes} multiply past the address space"
        )
    return n


def shape(schema: Schema, a: dict[str, np.ndarray]) -> dict[str, Any]:
    """The flat arrays of a checked message, shaped and checked as the Rust reader does."""
    s = schema
    if s.name == "FRAM":
        info = _record(s, "info", a["info"])
        if info["channels"] != 3:
            raise wire.malformed(s.name, f"{int(info['channels'])} channels, expected 3 (RGB)")
        w, h = int(info["width"]), int(info["height"])
        _exact(s, "pixels", a["pixels"], _count(s, "pixels", [w, h, 3]))
        try:
            name = a["name"].tobytes().decode("utf-8")
        except UnicodeDecodeError:
            raise wire.malformed(s.name, "array `name` is not UTF-8") from None
        return {"info": info, "pixels": a["pixels"].reshape(h, w, 3), "name": name}
    if s.name == "PEOP":
        info = _record(s, "info", a["info"])
        n = int(info["person_count"])
        k2, k3 = int(info["keypoint_2d_count"]), int(info["keypoint_3d_count"])
        bones = int(info["bone_count"])
        mw, mh = int(info["mask_width"]), int(info["mask_height"])
        hs, cs = int(info["heatmap_size"]), int(info["crop_size"])
        out = {"info": info}
        _exact(s, "persons", a["persons"], n)
        out["persons"] = a["persons"]
        for name, dims in (
            ("keypoints_2d", [n, k2, 3]),
            ("keypoints_3d", [n, k3, 4]),
            ("bone_rotations", [n, bones, 3]),
        ):
            _exact(s, name, a[name], _count(s, name, dims))
            out[name] = a[name].reshape(dims)
        for name in ("masks", "part_masks"):
            if len(a[name]):
                _exact(s, name, a[name], _count(s, name, [n, mw, mh]))
                out[name] = a[name].reshape(n, mh, mw)
            else:
                out[name] = a[name]
        _exact(s, "heatmaps", a["heatmaps"], _count(s, "heatmaps", [n, k2, hs, hs]))
        out["heatmaps"] = a["heatmaps"].reshape(n, k2, hs, hs)
        _exact(s, "crops", a["crops"], _count(s, "crops", [n, cs, cs, 3]))
        out["crops"] = a["crops"].reshape(n, cs, cs, 3)
        return out
    if s.name == "MESH":
        return _meshes(s, a)
    if s.name == "CONT":
        p = len(a["pairs"])
        _exact(s, "segmentation", a["segmentation"], p * 2 * REGION_COUNT)
        _exact(s, "signature", a["signature"], p * REGION_COUNT * REGION_COUNT)
        return {
            "pairs": a["pairs"],
            "segmentation": a["segmentation"].reshape(p, 2, REGION_COUNT),
            "signature": a["signature"].reshape(p, REGION_COUNT, REGION_COUNT),
        }
    if s.name == "SCEN":
        info = _record(s, "info", a["info"])
        n, bones = len(a["persons"]), int(info["bone_count"])
        dims = [n, bones, 3]
        _exact(s, "bone_rotations", a["bone_rotations"], _count(s, "bone_rotations", dims))
        out = {"info": info, "persons": a["persons"], "bone_rotations": a["bone_rotations"].reshape(dims)}
        out.update(_meshes(s, a))
        return out
    raise ReadError(f"no reader for schema {s.name}")


def decode(schema: Schema, header: Any, payload_address: int, payload_len: int) -> Message:
    """Reads a received sample in place: checks it (as Rust's `Arrays::check` and `Decode`) and
    returns its arrays as numpy views of the shared memory."""
    wire.check_arrays(schema, header, payload_len, payload_address)
    payload = wire.payload_view(payload_address, int(header.payload_len), writeable=False)
    return Message(schema, header, shape(schema, wire.decode_arrays(schema, header, payload)))
