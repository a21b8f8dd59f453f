//! Fuzzing the wire reader: `Arrays::check` and every message's `decode`, fed arbitrary headers and
//! payloads, must never panic and always answer with a `ReadError`; a message that decodes must be
//! safe to walk with its accessors.
//!
//! `cargo test -p troupe-schemas --test fuzz_wire` runs a few thousand inputs per target (set
//! `TROUPE_FUZZ_CASES` for more); the ignored tests run 1,000,000 per target:
//! `cargo test --release -p troupe-schemas --test fuzz_wire -- --ignored --nocapture`.

use proptest::collection::vec;
use proptest::prelude::*;
use troupe_schemas::*;

/// Inputs per target in the normal test run (CI), unless `TROUPE_FUZZ_CASES` says otherwise.
const CI_CASES: u32 = 3000;

/// A sample as it could arrive: any header, any payload, aligned or not.
#[derive(Debug, Clone)]
struct Sample {
    header: MessageHeader,
    payload: Vec<u8>,
    /// Read the payload one byte past an aligned start (a transport bug, or a hostile writer).
    misaligned: bool,
}

/// Decodes `sample` as every message type and walks whatever decodes. Panics are the failures.
fn read_every_way(sample: &Sample) {
    let mut buf = AlignedBuf::zeroed(sample.payload.len() + 1);
    let payload: &[u8] = if sample.misaligned {
        buf.as_mut_slice()[1..].copy_from_slice(&sample.payload);
        &buf.as_slice()[1..]
    } else {
        buf.as_mut_slice()[..sample.payload.len()].copy_from_slice(&sample.payload);
        &buf.as_slice()[..sample.payload.len()]
    };
    let h = &sample.header;
    let said = |e: ReadError| assert!(!e.to_string().is_empty());
    match Frame::decode(h, payload) {
        Ok(f) => assert_eq!(
            f.pixels.len() as u64,
            f.info.width as u64 * f.info.height as u64 * 3
        ),
        Err(e) => said(e),
    }
    match People::decode(h, payload) {
        Ok(p) => {
            for i in 0..p.persons.len() {
                p.keypoints_2d_of(i);
                p.bone_rotations_of(i);
                p.mask_of(i);
            }
        }
        Err(e) => said(e),
    }
    match Meshes::decode(h, payload) {
        Ok(m) => walk_meshes(&m),
        Err(e) => said(e),
    }
    match Contacts::decode(h, payload) {
        Ok(c) => {
            for i in 0..c.pairs.len() {
                assert_eq!(c.signature_of(i).len(), REGION_COUNT * REGION_COUNT);
            }
        }
        Err(e) => said(e),
    }
    match Scene::decode(h, payload) {
        Ok(s) => walk_meshes(&s.meshes),
        Err(e) => said(e),
    }
}

fn walk_meshes(m: &Meshes<'_>) {
    for mesh in m.iter() {
        let n = mesh.positions.len() as u32;
        assert!(mesh.triangles.iter().flatten().all(|&v| v < n));
        if let Some(l) = mesh.vertex_labels {
            assert_eq!(l.len(), mesh.positions.len());
        }
        if let Some(c) = mesh.vertex_colors {
            assert_eq!(c.len(), mesh.positions.len());
        }
    }
}

/// Small deterministic generator for message contents (faster than a strategy per byte).
struct Bits(u64);

impl Bits {
    fn next(&mut self) -> u64 {
        // splitmix64
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    /// `usual` nine times in ten, anything otherwise.
    fn mostly(&mut self, usual: u32) -> u32 {
        if self.below(10) == 0 {
            self.next() as u32
        } else {
            usual
        }
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
    fn floats(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| f32::from_bits(self.next() as u32)).collect()
    }
    /// Mostly small values, sometimes anything: sizes and counts that a reader must survive.
    fn count(&mut self) -> u32 {
        match self.below(8) {
            0 => self.next() as u32,
            1 => u32::MAX - self.below(4) as u32,
            _ => self.below(4) as u32,
        }
    }
}

fn camera(bits: &mut Bits) -> PinholeCamera {
    PinholeCamera {
        fx: f32::from_bits(bits.next() as u32),
        fy: 100.0,
        cx: 2.0,
        cy: 2.0,
        width: bits.count(),
        height: bits.count(),
    }
}

/// A well-formed message of schema `kind` (0..5) with small random sizes and contents.
fn valid_message(kind: u8, bits: &mut Bits) -> (MessageHeader, Vec<u8>) {
    let mut header = MessageHeader::default();
    let buf = match kind {
        0 => {
            let (w, h) = (bits.below(6) as u32, bits.below(6) as u32);
            let pixels = bits.bytes((w * h * 3) as usize);
            let name_len = bits.below(6) as usize;
            let name_bytes = bits.bytes(name_len);
            let name = String::from_utf8_lossy(&name_bytes).into_owned();
            let frame = Frame {
                info: FrameInfo::rgb8(w, h, camera(bits)),
                pixels: &pixels,
                name: &name,
            };
            encode_to_vec(&frame, &mut header)
        }
        1 => {
            let n = bits.below(3) as usize;
            let (k2, k3, bones) = (
                bits.below(4) as usize,
                bits.below(3) as usize,
                bits.below(3) as usize,
            );
            let (mw, mh) = (bits.below(4) as usize, bits.below(4) as usize);
            let with_masks = bits.below(2) == 0;
            let (hs, cs) = (bits.below(3) as usize, bits.below(3) as usize);
            let persons: Vec<PersonRecord> = (0..n)
                .map(|i| PersonRecord {
                    person_id: i as u32,
                    ..Default::default()
                })
                .collect();
            let (kp2, kp3, rot) = (
                bits.floats(n * k2 * 3),
                bits.floats(n * k3 * 4),
                bits.floats(n * bones * 3),
            );
            let mask_len = if with_masks { n * mw * mh } else { 0 };
            let (masks, parts) = (bits.bytes(mask_len), bits.bytes(mask_len));
            let heatmaps = bits.floats(n * k2 * hs * hs);
            let crops = bits.bytes(n * cs * cs * 3);
            let people = People {
                info: PeopleInfo {
                    person_count: n as u32,
                    keypoint_2d_count: k2 as u32,
                    keypoint_3d_count: k3 as u32,
                    bone_count: bones as u32,
                    mask_width: mw as u32,
                    mask_height: mh as u32,
                    heatmap_size: hs as u32,
                    crop_size: cs as u32,
                    camera: camera(bits),
                },
                persons: &persons,
                keypoints_2d: &kp2,
                keypoints_3d: &kp3,
                bone_rotations: &rot,
                masks: &masks,
                part_masks: &parts,
                heatmaps: &heatmaps,
                crops: &crops,
            };
            encode_to_vec(&people, &mut header)
        }
        2 => encode_to_vec(&meshes(bits).view(), &mut header),
        3 => {
            let p = bits.below(3) as usize;
            let pairs: Vec<PairRecord> = (0..p)
                .map(|i| PairRecord {
                    person_a: i as u32,
                    person_b: i as u32 + 1,
                    probability: 0.5,
                    reserved: 0,
                })
                .collect();
            let seg = bits.floats(p * 2 * REGION_COUNT);
            let sig = bits.floats(p * REGION_COUNT * REGION_COUNT);
            let contacts = Contacts {
                pairs: &pairs,
                segmentation: &seg,
                signature: &sig,
            };
            encode_to_vec(&contacts, &mut header)
        }
        _ => {
            let n = bits.below(3) as usize;
            let bones = bits.below(3) as usize;
            let persons = vec![PersonRecord::default(); n];
            let rot = bits.floats(n * bones * 3);
            let m = meshes(bits);
            let scene = Scene {
                info: SceneInfo {
                    camera: camera(bits),
                    bone_count: bones as u32,
                    reserved: 0,
                },
                persons: &persons,
                bone_rotations: &rot,
                meshes: m.view(),
            };
            encode_to_vec(&scene, &mut header)
        }
    };
    (header, buf.as_slice().to_vec())
}

fn meshes(bits: &mut Bits) -> MeshesBuf {
    let mut m = MeshesBuf::default();
    let labelled = bits.below(2) == 0;
    for i in 0..bits.below(3) {
        let v = bits.below(5) as usize + 1;
        let positions: Vec<[f32; 3]> = (0..v).map(|_| [0.0, 1.0, 2.0]).collect();
        let triangles: Vec<[u32; 3]> = (0..bits.below(4))
            .map(|_| {
                let mut t = || bits.below(v as u64) as u32;
                [t(), t(), t()]
            })
            .collect();
        let labels = vec![7u16; v];
        let colors = vec![[1u8; 4]; v];
        m.push(
            i as u32,
            MeshKind::Body,
            [255; 4],
            &positions,
            &triangles,
            labelled.then_some(&labels[..]),
            labelled.then_some(&colors[..]),
        );
    }
    m
}

/// One change to a header field: which field (by number) and the value's source.
fn mutate_header(h: &mut MessageHeader, field: u8, value: u64, bits: &mut Bits) {
    // near the old value, or anything
    let near = |old: u64, bits: &mut Bits| match bits.below(3) {
        0 => value,
        1 => old.wrapping_add(bits.below(33)).wrapping_sub(16),
        _ => old.wrapping_add(16 * bits.below(5)).wrapping_sub(32),
    };
    let i = bits.below(MAX_ARRAYS as u64) as usize;
    match field % 8 {
        0 => h.schema_id = value as u32,
        1 => h.schema_version = value as u32,
        2 => h.flags = value as u32,
        3 => h.array_count = near(h.array_count as u64, bits) as u32,
        4 => h.payload_len = near(h.payload_len, bits),
        5 => h.arrays[i].offset = near(h.arrays[i].offset, bits),
        6 => h.arrays[i].byte_len = near(h.arrays[i].byte_len, bits),
        _ => {
            // swap two arrays' places
            let j = bits.below(MAX_ARRAYS as u64) as usize;
            h.arrays.swap(i, j);
        }
    }
}

/// Well-formed messages of every type, then bytes of their payload (record fields included:
/// counts, sizes) and fields of their header overwritten.
fn mutated_samples() -> impl Strategy<Value = Sample> {
    (
        0u8..5,
        any::<u64>(),
        vec((any::<u16>(), any::<u32>(), 0u8..4), 0..6),
        vec((any::<u8>(), any::<u64>()), 0..3),
        prop::bool::weighted(0.05),
        0usize..3,
    )
        .prop_map(|(kind, seed, writes, fields, misaligned, cut)| {
            let mut bits = Bits(seed);
            let (mut header, mut payload) = valid_message(kind, &mut bits);
            for (at, value, how) in writes {
                // a byte anywhere, or a whole u32 (a count, a size) in the first records, where
                // the sizes that the other arrays are checked against live
                let at = at as usize;
                match how {
                    0 if !payload.is_empty() => {
                        let at = at % payload.len();
                        payload[at] = value as u8;
                    }
                    _ if payload.len() >= 4 => {
                        let at = 4 * (at % (payload.len().min(96) / 4));
                        let value = match how {
                            1 => value,
                            2 => u32::MAX - value % 4,
                            _ => value % 1024,
                        };
                        payload[at..at + 4].copy_from_slice(&value.to_le_bytes());
                    }
                    _ => {}
                }
            }
            for (field, value) in fields {
                mutate_header(&mut header, field, value, &mut bits);
            }
            // sometimes fewer bytes arrive than were written
            let keep = payload.len().saturating_sub(cut * bits.below(24) as usize);
            payload.truncate(keep);
            Sample {
                header,
                payload,
                misaligned,
            }
        })
}

/// Headers of any content (schema ids and versions mostly plausible, so that checking gets past
/// them) over payloads of any bytes.
fn arbitrary_samples() -> impl Strategy<Value = Sample> {
    (
        vec(any::<u8>(), 0..512),
        any::<[u64; 2 * MAX_ARRAYS]>(),
        any::<u64>(),
        prop::bool::weighted(0.05),
    )
        .prop_map(|(payload, table, seed, misaligned)| {
            let mut bits = Bits(seed);
            let schemas = [
                (
                    FrameSchema::id(),
                    FrameSchema::VERSION,
                    FrameSchema::ARRAY_COUNT,
                ),
                (
                    PeopleSchema::id(),
                    PeopleSchema::VERSION,
                    PeopleSchema::ARRAY_COUNT,
                ),
                (
                    MeshesSchema::id(),
                    MeshesSchema::VERSION,
                    MeshesSchema::ARRAY_COUNT,
                ),
                (
                    ContactsSchema::id(),
                    ContactsSchema::VERSION,
                    ContactsSchema::ARRAY_COUNT,
                ),
                (
                    SceneSchema::id(),
                    SceneSchema::VERSION,
                    SceneSchema::ARRAY_COUNT,
                ),
            ];
            let (id, version, count) = schemas[bits.below(5) as usize];
            let len = payload.len() as u64;
            let mut header = MessageHeader {
                schema_id: bits.mostly(id),
                schema_version: bits.mostly(version),
                flags: bits.mostly(0),
                array_count: bits.mostly(count as u32),
                payload_len: match bits.below(4) {
                    0 => bits.next(),
                    _ => bits.below(len + 1),
                },
                ..Default::default()
            };
            for (i, a) in header.arrays.iter_mut().enumerate() {
                let (o, l) = (table[2 * i], table[2 * i + 1]);
                // in range and aligned most of the time, anything otherwise
                a.offset = if o % 8 == 0 {
                    o
                } else {
                    16 * ((o >> 3) % (len / 16 + 1))
                };
                a.byte_len = if l % 8 == 0 { l } else { (l >> 3) % (len + 1) };
            }
            Sample {
                header,
                payload,
                misaligned,
            }
        })
}

troupe_tests::fuzz_runner!();

troupe_tests::fuzz_tests!(
    |cases| fuzz("wire, mutated messages", mutated_samples(), cases, |s| {
        read_every_way(&s)
    }),
    CI_CASES,
    readers_survive_mutated_messages,
    readers_survive_a_million_mutated_messages
);
troupe_tests::fuzz_tests!(
    |cases| fuzz("wire, arbitrary samples", arbitrary_samples(), cases, |s| {
        read_every_way(&s)
    }),
    CI_CASES,
    readers_survive_arbitrary_headers_and_payloads,
    readers_survive_a_million_arbitrary_samples
);

#[test]
fn a_valid_message_of_each_type_decodes() {
    // the generator itself must make messages that read back, or the mutations start from nothing
    for kind in 0..5 {
        for seed in 0..50 {
            let (header, payload) = valid_message(kind, &mut Bits(seed));
            let mut buf = AlignedBuf::zeroed(payload.len());
            buf.as_mut_slice().copy_from_slice(&payload);
            let p = buf.as_slice();
            let ok = match kind {
                0 => Frame::decode(&header, p).map(|_| ()),
                1 => People::decode(&header, p).map(|_| ()),
                2 => Meshes::decode(&header, p).map(|_| ()),
                3 => Contacts::decode(&header, p).map(|_| ()),
                _ => Scene::decode(&header, p).map(|_| ()),
            };
            assert!(ok.is_ok(), "kind {kind}, seed {seed}: {ok:?}");
        }
    }
}

#[test]
fn sizes_that_overflow_are_refused_not_wrapped() {
    // found by the fuzzing: `width * height * 3` overflowed (a panic in debug builds; in release a
    // wrapped product could pass the length check)
    let pixels = [0u8; 3];
    let frame = Frame {
        info: FrameInfo::rgb8(u32::MAX, u32::MAX, PinholeCamera::from_fov(1, 1, 60.0)),
        pixels: &pixels,
        name: "x",
    };
    let mut header = MessageHeader::default();
    let buf = encode_to_vec(&frame, &mut header);
    let e = Frame::decode(&header, buf.as_slice()).unwrap_err();
    assert!(
        matches!(&e, ReadError::Malformed { what, .. } if what.contains("`pixels`")),
        "{e}"
    );
}

#[test]
fn an_empty_aligned_buffer_is_aligned() {
    // found by the fuzzing: an empty `AlignedBuf` was only 8-byte aligned
    let buf = AlignedBuf::zeroed(0);
    assert_eq!(buf.as_slice().as_ptr() as usize % ARRAY_ALIGN, 0);
}
