//! Prints the wire form of every message as JSON, from the Rust definitions: the header's layout and
//! the type names iceoryx2 compares, each record's fields with their offsets, and each schema's
//! name, id, version and arrays. The Python stage SDK reads its copy,
//! `python/troupe_stage/schemas.json`; `tests/tests/python.rs` fails when that copy differs from
//! what this prints, so a schema change that forgets Python fails a test. Refresh the copy with
//! `cargo run -p troupe-tests --bin troupe-schemas-json > python/troupe_stage/schemas.json`.
//!
//! Offsets and sizes come from the compiler (`offset_of!`, `size_of`); each field's element type is
//! written here and checked against the field's size, and the fields must cover the record without
//! gaps, so a field added to a record without being added here stops this program.

use std::mem::{align_of, offset_of, size_of};

use serde_json::{json, Value};
use troupe_schemas::*;

/// Size of a field, from a projection.
fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
    size_of::<F>()
}

fn dtype_size(dtype: &str) -> usize {
    match dtype {
        "u8" | "i8" => 1,
        "u16" | "i16" => 2,
        "u32" | "i32" | "f32" => 4,
        "u64" | "i64" | "f64" => 8,
        // the one record held inside others
        "PinholeCamera" => size_of::<PinholeCamera>(),
        other => panic!("unknown element type {other}"),
    }
}

/// One record field: `field!(Type, name, "f32", [4])` (shape `[]` for a scalar).
macro_rules! field {
    ($t:ty, $name:ident, $dtype:literal, [$($n:expr),*]) => {{
        let shape: Vec<usize> = vec![$($n),*];
        let size = field_size::<$t, _>(|r| &r.$name);
        let want = dtype_size($dtype) * shape.iter().product::<usize>();
        assert_eq!(size, want, "{}.{}: {size} bytes, described as {want}", stringify!($t), stringify!($name));
        (stringify!($name), offset_of!($t, $name), $dtype, shape, size)
    }};
}

/// A record: its size, alignment and fields, which must cover it without gaps.
fn record<T>(name: &str, fields: Vec<(&str, usize, &str, Vec<usize>, usize)>) -> Value {
    let mut end = 0;
    for (f, offset, _, _, size) in &fields {
        assert_eq!(
            *offset, end,
            "{name}.{f} starts at {offset}, expected {end}: a gap or a missing field"
        );
        end = offset + size;
    }
    assert_eq!(
        end,
        size_of::<T>(),
        "{name}: fields cover {end} of {} bytes",
        size_of::<T>()
    );
    json!({
        "size": size_of::<T>(),
        "align": align_of::<T>(),
        "fields": fields.iter().map(|(f, offset, dtype, shape, _)| json!({
            "name": f, "offset": offset, "dtype": dtype, "shape": shape,
        })).collect::<Vec<_>>(),
    })
}

/// A schema: identity and its arrays in payload order, each `(name, element)`, the element being a
/// number type, a record's name, or `text` (UTF-8 bytes).
fn schema<S: Schema>(arrays: &[(&str, &str)]) -> Value {
    assert_eq!(
        arrays.len(),
        S::ARRAY_COUNT,
        "{}: {} arrays described, it has {}",
        S::NAME,
        arrays.len(),
        S::ARRAY_COUNT
    );
    json!({
        "name": S::NAME,
        "title": S::TITLE,
        "id": S::id(),
        "version": S::VERSION,
        "arrays": arrays.iter().map(|(n, e)| json!({"name": n, "element": e})).collect::<Vec<_>>(),
    })
}

fn main() {
    let (payload_type, header_type) = troupe_graph::transport::edge_type_names();
    let header = record::<MessageHeader>(
        "MessageHeader",
        vec![
            field!(MessageHeader, schema_id, "u32", []),
            field!(MessageHeader, schema_version, "u32", []),
            field!(MessageHeader, run_id, "u64", []),
            field!(MessageHeader, stream_id, "u32", []),
            field!(MessageHeader, flags, "u32", []),
            field!(MessageHeader, frame_index, "u64", []),
            field!(MessageHeader, timestamp_ns, "u64", []),
            field!(MessageHeader, payload_len, "u64", []),
            field!(MessageHeader, array_count, "u32", []),
            field!(MessageHeader, reserved, "u32", []),
            // offset and byte length of each array (ArrayRef, two u64)
            field!(MessageHeader, arrays, "u64", [MAX_ARRAYS, 2]),
        ],
    );
    assert_eq!(size_of::<ArrayRef>(), 16);
    let camera = record::<PinholeCamera>(
        "PinholeCamera",
        vec![
            field!(PinholeCamera, fx, "f32", []),
            field!(PinholeCamera, fy, "f32", []),
            field!(PinholeCamera, cx, "f32", []),
            field!(PinholeCamera, cy, "f32", []),
            field!(PinholeCamera, width, "u32", []),
            field!(PinholeCamera, height, "u32", []),
        ],
    );
    let frame_info = record::<FrameInfo>(
        "FrameInfo",
        vec![
            field!(FrameInfo, width, "u32", []),
            field!(FrameInfo, height, "u32", []),
            field!(FrameInfo, channels, "u32", []),
            field!(FrameInfo, source_bit_depth, "u32", []),
            field!(FrameInfo, camera, "PinholeCamera", []),
            field!(FrameInfo, time_ns, "i64", []),
        ],
    );
    let people_info = record::<PeopleInfo>(
        "PeopleInfo",
        vec![
            field!(PeopleInfo, person_count, "u32", []),
            field!(PeopleInfo, keypoint_2d_count, "u32", []),
            field!(PeopleInfo, keypoint_3d_count, "u32", []),
            field!(PeopleInfo, bone_count, "u32", []),
            field!(PeopleInfo, mask_width, "u32", []),
            field!(PeopleInfo, mask_height, "u32", []),
            field!(PeopleInfo, heatmap_size, "u32", []),
            field!(PeopleInfo, crop_size, "u32", []),
            field!(PeopleInfo, camera, "PinholeCamera", []),
        ],
    );
    let scene_info = record::<SceneInfo>(
        "SceneInfo",
        vec![
            field!(SceneInfo, camera, "PinholeCamera", []),
            field!(SceneInfo, bone_count, "u32", []),
            field!(SceneInfo, reserved, "u32", []),
        ],
    );
    let records = json!({
        "PinholeCamera": camera,
        "FrameInfo": frame_info,
        "PersonRecord": record::<PersonRecord>("PersonRecord", vec![
            field!(PersonRecord, person_id, "u32", []),
            field!(PersonRecord, score, "f32", []),
            field!(PersonRecord, bbox, "f32", [4]),
            field!(PersonRecord, weak_camera, "f32", [3]),
            field!(PersonRecord, translation, "f32", [3]),
            field!(PersonRecord, global_rotation, "f32", [3]),
            field!(PersonRecord, shape, "f32", [6]),
            field!(PersonRecord, height_m, "f32", []),
            field!(PersonRecord, reserved, "u32", [2]),
        ]),
        "PeopleInfo": people_info,
        "MeshRecord": record::<MeshRecord>("MeshRecord", vec![
            field!(MeshRecord, person_id, "u32", []),
            field!(MeshRecord, kind, "u32", []),
            field!(MeshRecord, vertex_start, "u32", []),
            field!(MeshRecord, vertex_count, "u32", []),
            field!(MeshRecord, triangle_start, "u32", []),
            field!(MeshRecord, triangle_count, "u32", []),
            field!(MeshRecord, color, "u8", [4]),
            field!(MeshRecord, reserved, "u32", []),
        ]),
        "PairRecord": record::<PairRecord>("PairRecord", vec![
            field!(PairRecord, person_a, "u32", []),
            field!(PairRecord, person_b, "u32", []),
            field!(PairRecord, probability, "f32", []),
            field!(PairRecord, reserved, "u32", []),
        ]),
        "SceneInfo": scene_info,
    });
    let meshes_arrays = [
        ("meshes", "MeshRecord"),
        ("positions", "f32"),
        ("triangles", "u32"),
        ("vertex_labels", "u16"),
        ("vertex_colors", "u8"),
    ];
    let mut scene_arrays = vec![
        ("info", "SceneInfo"),
        ("persons", "PersonRecord"),
        ("bone_rotations", "f32"),
    ];
    scene_arrays.extend(meshes_arrays);
    let out = json!({
        "generated_by": "cargo run -p troupe-tests --bin troupe-schemas-json",
        "payload_type_name": payload_type,
        "header_type_name": header_type,
        "array_align": ARRAY_ALIGN,
        "max_arrays": MAX_ARRAYS,
        "flag_end_of_stream": FLAG_END_OF_STREAM,
        "region_count": REGION_COUNT,
        "header": header,
        "records": records,
        "mesh_kinds": { "Body": MeshKind::Body as u32 },
        "schemas": [
            schema::<FrameSchema>(&[("info", "FrameInfo"), ("pixels", "u8"), ("name", "text")]),
            schema::<PeopleSchema>(&[
                ("info", "PeopleInfo"), ("persons", "PersonRecord"), ("keypoints_2d", "f32"),
                ("keypoints_3d", "f32"), ("bone_rotations", "f32"), ("masks", "u8"),
                ("part_masks", "u8"), ("heatmaps", "f32"), ("crops", "u8"),
            ]),
            schema::<MeshesSchema>(&meshes_arrays),
            schema::<ContactsSchema>(&[("pairs", "PairRecord"), ("segmentation", "f32"), ("signature", "f32")]),
            schema::<SceneSchema>(&scene_arrays),
        ],
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
}
