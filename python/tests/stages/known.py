"""The known content of the Rust test stages (`tests/src/lib.rs`), in numpy: what `troupe-test-emit`
sends for frame `i` on each output and what `troupe-test-check` expects, so that Python stages can
emit and check it. f32 arithmetic in the same order as the Rust code, so the bytes are the same."""

import ctypes

import numpy as np

from troupe_stage import RECORDS

FRAME_W, FRAME_H = 32, 24
_libm = ctypes.CDLL("libm.so.6")
_libm.tanf.restype = ctypes.c_float
_libm.tanf.argtypes = [ctypes.c_float]
f32 = np.float32


def camera(w: int, h: int, fov_deg: float = 60.0) -> np.void:
    side = f32(max(w, h))
    radians = f32(fov_deg) * f32(np.pi / 180.0)  # Rust's f32 to_radians: x * (PI / 180) in f32
    f = f32(f32(0.5) * side) / f32(_libm.tanf(f32(f32(0.5) * radians)))
    c = np.zeros(1, RECORDS["PinholeCamera"])
    c["fx"] = c["fy"] = f
    c["cx"], c["cy"] = f32(0.5) * f32(w), f32(0.5) * f32(h)
    c["width"], c["height"] = w, h
    return c[0]


def frame_pixels(i: int, w: int, h: int) -> np.ndarray:
    k = np.arange(w * h * 3, dtype=np.uint64)
    return ((k * 7 + i * 13) % 251).astype(np.uint8)


def frame_info(w: int, h: int) -> np.ndarray:
    info = np.zeros(1, RECORDS["FrameInfo"])
    info["width"], info["height"], info["channels"], info["source_bit_depth"] = w, h, 3, 8
    info["camera"] = camera(w, h)
    return info


def frame_name(i: int) -> str:
    return f"frame-{i}.png"


def _f(n: int, i: int) -> np.ndarray:
    return np.arange(n, dtype=f32) * f32(0.5) + f32(i)


def people_for(i: int) -> dict:
    n, mw, mh, hs, cs, bones = 2, 8, 6, 4, 4, 24
    info = np.zeros(1, RECORDS["PeopleInfo"])
    for k, v in dict(
        person_count=n, keypoint_2d_count=17, keypoint_3d_count=33, bone_count=bones,
        mask_width=mw, mask_height=mh, heatmap_size=hs, crop_size=cs,
    ).items():
        info[k] = v
    info["camera"] = camera(FRAME_W, FRAME_H)
    persons = np.zeros(n, RECORDS["PersonRecord"])
    persons["person_id"] = np.arange(n)
    persons["score"] = f32(0.9)
    persons["bbox"] = [[_f(n, i)[p], 1.0, 2.0, 3.0] for p in range(n)]
    persons["translation"] = [0.0, 0.0, f32(3.0) + f32(i)]
    persons["shape"] = f32(0.5)
    persons["height_m"] = f32(1.75)
    k = np.arange(n * mw * mh)
    return {
        "info": info,
        "persons": persons,
        "keypoints_2d": _f(n * 17 * 3, i),
        "keypoints_3d": _f(n * 33 * 4, i),
        "bone_rotations": _f(n * bones * 3, i),
        "masks": (k % 2 * 255).astype(np.uint8),
        "part_masks": (k % 76).astype(np.uint8),
        "heatmaps": _f(n * 17 * hs * hs, i),
        "crops": ((np.arange(n * cs * cs * 3) + i) % 256).astype(np.uint8),
    }


def meshes_for(i: int) -> dict:
    meshes = np.zeros(2, RECORDS["MeshRecord"])
    positions, triangles = [], []
    for p in range(2):
        x = f32(p) + f32(i) * f32(0.01)
        positions += [[x, 0, 3], [x + f32(0.3), 0, 3], [x, f32(0.3), 3], [x, 0, f32(3.3)]]
        triangles += [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
        meshes[p] = (p, 0, 4 * p, 4, 4 * p, 4, (200, 100, 50, 255), 0)
    return {
        "meshes": meshes,
        "positions": np.array(positions, f32),
        "triangles": np.array(triangles, np.uint32),
        "vertex_labels": np.tile(np.arange(4, dtype=np.uint16), 2),
        "vertex_colors": np.zeros((0, 4), np.uint8),
    }


def contacts_for(i: int) -> dict:
    pairs = np.zeros(1, RECORDS["PairRecord"])
    pairs[0] = (0, 1, f32(0.75), 0)
    k = np.arange(75 * 75, dtype=np.uint64)
    return {
        "pairs": pairs,
        "segmentation": (np.arange(150, dtype=f32) + f32(i)) / f32(200.0),
        "signature": ((k + i) % 97).astype(f32) / f32(97.0),
    }


def scene_info() -> np.ndarray:
    info = np.zeros(1, RECORDS["SceneInfo"])
    info["camera"] = camera(FRAME_W, FRAME_H)
    info["bone_count"] = 24
    return info


def scene_for(i: int) -> dict:
    p = people_for(i)
    return {
        "info": scene_info(),
        "persons": p["persons"],
        "bone_rotations": p["bone_rotations"],
        **meshes_for(i),
    }


def frame_for(i: int, w: int = FRAME_W, h: int = FRAME_H) -> dict:
    return {"info": frame_info(w, h), "pixels": frame_pixels(i, w, h), "name": frame_name(i)}


def same(message, want: dict) -> bool:
    """Whether a received message holds exactly `want`'s arrays, byte for byte."""
    for name, value in want.items():
        got = message.arrays[name]
        if isinstance(value, str):
            if got != value:
                return False
            continue
        got = np.asarray([got]) if isinstance(got, np.void) else np.asarray(got)
        value = np.asarray(value)
        if got.dtype != value.dtype and value.size:
            return False
        if got.reshape(-1).view(np.uint8).tobytes() != value.reshape(-1).view(np.uint8).tobytes():
            return False
    return True
