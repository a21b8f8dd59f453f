//! The wire form shared by every message: a fixed `#[repr(C)]` header that iceoryx2 carries as the
//! sample's user header, and a byte payload that holds the message's arrays back to back, each starting
//! on a 16-byte boundary. Readers take the arrays as slices of the payload without copying.

use core::mem::{align_of, size_of};

use iceoryx2::prelude::ZeroCopySend;

/// Most arrays any message carries. Raising it changes the header layout: bump every schema version.
pub const MAX_ARRAYS: usize = 12;

/// Every array in the payload starts on a multiple of this many bytes (the payload itself is aligned
/// to it as well), so any array of `f32`, `u32`, `u64` or a `#[repr(C)]` record can be read in place.
pub const ARRAY_ALIGN: usize = 16;

/// Header flag: this message carries no data and says that its stream has ended.
pub const FLAG_END_OF_STREAM: u32 = 1;

/// Where one array lies in the payload.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
pub struct ArrayRef {
    /// Byte offset from the start of the payload (a multiple of [`ARRAY_ALIGN`]).
    pub offset: u64,
    /// Length in bytes (a multiple of the element size).
    pub byte_len: u64,
}

/// The user header of every Troupe sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct MessageHeader {
    /// Four ASCII bytes naming the schema, e.g. `b"FRAM"` as a little-endian `u32`.
    pub schema_id: u32,
    pub schema_version: u32,
    /// The run this message belongs to (the launcher hands it out).
    pub run_id: u64,
    /// Which input stream (camera, video file) the frame came from.
    pub stream_id: u32,
    /// [`FLAG_END_OF_STREAM`] or 0.
    pub flags: u32,
    /// Index of the frame within its stream; messages about one frame share it.
    pub frame_index: u64,
    /// Capture or decode time of the frame, nanoseconds since the Unix epoch (0 when unknown).
    pub timestamp_ns: u64,
    /// Bytes of the payload that the arrays use (the loaned payload may be longer).
    pub payload_len: u64,
    /// How many entries of `arrays` are used.
    pub array_count: u32,
    pub reserved: u32,
    pub arrays: [ArrayRef; MAX_ARRAYS],
}

impl Default for MessageHeader {
    fn default() -> Self {
        Self {
            schema_id: 0,
            schema_version: 0,
            run_id: 0,
            stream_id: 0,
            flags: 0,
            frame_index: 0,
            timestamp_ns: 0,
            payload_len: 0,
            array_count: 0,
            reserved: 0,
            arrays: [ArrayRef::default(); MAX_ARRAYS],
        }
    }
}

/// Which frame of which stream a message is about: the key that stages join on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FrameKey {
    pub stream_id: u32,
    pub frame_index: u64,
}

impl MessageHeader {
    pub fn key(&self) -> FrameKey {
        FrameKey {
            stream_id: self.stream_id,
            frame_index: self.frame_index,
        }
    }

    pub fn is_end_of_stream(&self) -> bool {
        self.flags & FLAG_END_OF_STREAM != 0
    }

    pub fn schema_name(&self) -> String {
        fourcc_name(self.schema_id)
    }
}

/// The identity of a message type.
pub trait Schema {
    /// Four ASCII characters, e.g. `"FRAM"`.
    const NAME: &'static str;
    /// The message type's name, for people: `"Frame"`.
    const TITLE: &'static str;
    const VERSION: u32;
    /// Number of arrays in this schema's payload, in a fixed order.
    const ARRAY_COUNT: usize;

    fn id() -> u32 {
        fourcc(Self::NAME)
    }
}

/// `"FRAM"` -> its four bytes as a little-endian `u32`.
pub const fn fourcc(name: &str) -> u32 {
    let b = name.as_bytes();
    assert!(b.len() == 4, "schema names are four ASCII characters");
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

pub fn fourcc_name(id: u32) -> String {
    id.to_le_bytes()
        .iter()
        .map(|&c| if c.is_ascii_graphic() { c as char } else { '?' })
        .collect()
}

/// Why a received message could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReadError {
    #[error("wrong schema: expected a {expected} message, got {found}; the output feeding this input produces another message type (run `troupe check` on the graph)")]
    WrongSchema { expected: String, found: String },
    #[error("wrong version of {schema}: expected version {expected}, got {found}; rebuild all stages from the same Troupe version")]
    WrongVersion {
        schema: String,
        expected: u32,
        found: u32,
    },
    #[error("truncated {schema} message: {what}")]
    Truncated { schema: String, what: String },
    #[error("malformed {schema} message: {what}")]
    Malformed { schema: String, what: String },
}

/// Length in bytes that `lens` (byte lengths of each array, in order) need in the payload.
pub fn payload_len_for(lens: &[usize]) -> usize {
    let mut end = 0;
    for &len in lens {
        end = align_up(end) + len;
    }
    end
}

fn align_up(n: usize) -> usize {
    n.div_ceil(ARRAY_ALIGN) * ARRAY_ALIGN
}

/// Fills in the header's array table and lengths for arrays of the given byte lengths and returns
/// each array's byte range in the payload.
pub fn layout_arrays<S: Schema>(
    header: &mut MessageHeader,
    lens: &[usize],
) -> Vec<core::ops::Range<usize>> {
    assert_eq!(
        lens.len(),
        S::ARRAY_COUNT,
        "{} has {} arrays",
        S::NAME,
        S::ARRAY_COUNT
    );
    header.schema_id = S::id();
    header.schema_version = S::VERSION;
    header.array_count = lens.len() as u32;
    let mut ranges = Vec::with_capacity(lens.len());
    let mut end = 0;
    for (i, &len) in lens.iter().enumerate() {
        let start = align_up(end);
        header.arrays[i] = ArrayRef {
            offset: start as u64,
            byte_len: len as u64,
        };
        ranges.push(start..start + len);
        end = start + len;
    }
    header.payload_len = end as u64;
    ranges
}

/// A received message whose header has been checked against its schema: its arrays can be taken as
/// typed slices of the payload.
#[derive(Debug, Clone, Copy)]
pub struct Arrays<'a> {
    schema: &'static str,
    header: &'a MessageHeader,
    payload: &'a [u8],
}

impl<'a> Arrays<'a> {
    /// Checks schema id, version, the array table and that every array lies inside `payload`.
    pub fn check<S: Schema>(
        header: &'a MessageHeader,
        payload: &'a [u8],
    ) -> Result<Self, ReadError> {
        if header.schema_id != S::id() {
            return Err(ReadError::WrongSchema {
                expected: S::NAME.into(),
                found: fourcc_name(header.schema_id),
            });
        }
        if header.schema_version != S::VERSION {
            return Err(ReadError::WrongVersion {
                schema: S::NAME.into(),
                expected: S::VERSION,
                found: header.schema_version,
            });
        }
        let truncated = |what: String| ReadError::Truncated {
            schema: S::NAME.into(),
            what,
        };
        if header.is_end_of_stream() {
            return Err(ReadError::Malformed {
                schema: S::NAME.into(),
                what: "an end-of-stream marker carries no data".into(),
            });
        }
        if header.array_count as usize != S::ARRAY_COUNT {
            return Err(ReadError::Malformed {
                schema: S::NAME.into(),
                what: format!("{} arrays, expected {}", header.array_count, S::ARRAY_COUNT),
            });
        }
        if (header.payload_len as usize) > payload.len() {
            return Err(truncated(format!(
                "header says {} payload bytes, only {} arrived",
                header.payload_len,
                payload.len()
            )));
        }
        if !(payload.as_ptr() as usize).is_multiple_of(ARRAY_ALIGN) {
            return Err(ReadError::Malformed {
                schema: S::NAME.into(),
                what: format!("payload is not {ARRAY_ALIGN}-byte aligned"),
            });
        }
        for (i, a) in header.arrays[..S::ARRAY_COUNT].iter().enumerate() {
            if !(a.offset as usize).is_multiple_of(ARRAY_ALIGN) {
                return Err(ReadError::Malformed {
                    schema: S::NAME.into(),
                    what: format!("array {i} starts at unaligned offset {}", a.offset),
                });
            }
            let end = a.offset.checked_add(a.byte_len);
            if end.is_none_or(|end| end > header.payload_len) {
                return Err(truncated(format!(
                    "array {i} ({} bytes at offset {}) runs past the {}-byte payload",
                    a.byte_len, a.offset, header.payload_len
                )));
            }
        }
        Ok(Self {
            schema: S::NAME,
            header,
            payload,
        })
    }

    pub fn header(&self) -> &'a MessageHeader {
        self.header
    }

    /// Array `index` as a slice of `T`, without copying.
    pub fn slice<T: bytemuck::Pod>(&self, index: usize, name: &str) -> Result<&'a [T], ReadError> {
        debug_assert!(align_of::<T>() <= ARRAY_ALIGN);
        let a = self.header.arrays[index];
        let bytes = &self.payload[a.offset as usize..(a.offset + a.byte_len) as usize];
        bytemuck::try_cast_slice(bytes).map_err(|_| ReadError::Malformed {
            schema: self.schema.into(),
            what: format!(
                "array `{name}` has {} bytes, not a multiple of its {}-byte elements",
                bytes.len(),
                size_of::<T>()
            ),
        })
    }

    /// Array `index` holding exactly `len` elements of `T`.
    pub fn slice_exact<T: bytemuck::Pod>(
        &self,
        index: usize,
        name: &str,
        len: usize,
    ) -> Result<&'a [T], ReadError> {
        let s = self.slice::<T>(index, name)?;
        if s.len() != len {
            return Err(ReadError::Truncated {
                schema: self.schema.into(),
                what: format!("array `{name}` has {} elements, expected {len}", s.len()),
            });
        }
        Ok(s)
    }

    /// Array `index` holding exactly one `T` record.
    pub fn record<T: bytemuck::Pod>(&self, index: usize, name: &str) -> Result<&'a T, ReadError> {
        Ok(&self.slice_exact::<T>(index, name, 1)?[0])
    }

    /// Array `index` as UTF-8 text.
    pub fn text(&self, index: usize, name: &str) -> Result<&'a str, ReadError> {
        let bytes = self.slice::<u8>(index, name)?;
        core::str::from_utf8(bytes).map_err(|_| ReadError::Malformed {
            schema: self.schema.into(),
            what: format!("array `{name}` is not UTF-8"),
        })
    }

    /// The product of `sizes` (an element count made of the counts in a header record), or an error
    /// when it overflows: counts are the sender's word, and a wrapped product could pass a length
    /// check and send a reader's indexing out of bounds.
    pub fn count(&self, name: &str, sizes: &[usize]) -> Result<usize, ReadError> {
        sizes
            .iter()
            .try_fold(1usize, |n, &s| n.checked_mul(s))
            .ok_or_else(|| {
                self.malformed(format!(
                    "array `{name}`: its sizes {sizes:?} multiply past the address space"
                ))
            })
    }

    pub fn malformed(&self, what: impl Into<String>) -> ReadError {
        ReadError::Malformed {
            schema: self.schema.into(),
            what: what.into(),
        }
    }
}

/// A message that can be written into a payload: its arrays as bytes, in schema order.
pub trait Encode {
    type Schema: Schema;
    fn arrays(&self) -> Vec<&[u8]>;
}

/// A message that can be read from a received sample without copying.
pub trait Decode<'a>: Sized {
    type Schema: Schema;
    fn decode(header: &'a MessageHeader, payload: &'a [u8]) -> Result<Self, ReadError>;
}

/// Encodes `msg` into a fresh, aligned buffer: used by tests and by transports without shared memory.
pub fn encode_to_vec<M: Encode>(msg: &M, header: &mut MessageHeader) -> AlignedBuf {
    let arrays = msg.arrays();
    let lens: Vec<usize> = arrays.iter().map(|a| a.len()).collect();
    let ranges = layout_arrays::<M::Schema>(header, &lens);
    let mut buf = AlignedBuf::zeroed(header.payload_len as usize);
    for (a, r) in arrays.into_iter().zip(ranges) {
        buf.as_mut_slice()[r].copy_from_slice(a);
    }
    buf
}

/// Lays `msg` out into `payload` (at least `payload_len_for` its array lengths) and fills `header`.
pub fn encode_into<M: Encode>(msg: &M, header: &mut MessageHeader, payload: &mut [u8]) {
    let arrays = msg.arrays();
    let lens: Vec<usize> = arrays.iter().map(|a| a.len()).collect();
    let ranges = layout_arrays::<M::Schema>(header, &lens);
    let mut cursor = 0;
    for (a, r) in arrays.into_iter().zip(ranges) {
        // zero the alignment gap so that no stale bytes of an earlier sample travel
        payload[cursor..r.start].fill(0);
        cursor = r.end;
        payload[r].copy_from_slice(a);
    }
}

/// A heap buffer aligned to [`ARRAY_ALIGN`].
pub struct AlignedBuf {
    words: Vec<Block>,
    len: usize,
}

/// 16 bytes aligned to 16. (`[u64; 2]` is aligned to 8 only: an empty buffer's dangling pointer,
/// or an allocator that gives 8, made a misaligned payload; the fuzz tests found the empty case.)
#[repr(C, align(16))]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Block([u8; ARRAY_ALIGN]);

impl AlignedBuf {
    pub fn zeroed(len: usize) -> Self {
        Self {
            words: vec![Block([0; ARRAY_ALIGN]); len.div_ceil(ARRAY_ALIGN)],
            len,
        }
    }
    pub fn as_slice(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut(&mut self.words)[..self.len]
    }
}
