//! Each stage's Rerun recording. Every stage of a run logs to the same application and recording id
//! (the launcher hands it out), so the viewer shows one recording; each stage writes its own `.rrd`
//! file (`<out>/rerun/<stage>.rrd`) or streams to a running viewer.
//!
//! Logging never blocks the data path: log calls are closures sent to a logging thread over a bounded
//! channel; when the channel is full the entry is dropped and counted, never waited for.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use crossbeam_channel::{bounded, Sender, TrySendError};
use troupe_schemas::FrameKey;

pub use rerun;

/// Where a run's recording goes.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "mode", rename_all = "lowercase")]
pub enum RerunSink {
    /// One `.rrd` file per stage in `dir`.
    Save {
        dir: std::path::PathBuf,
    },
    /// Stream to a viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect {
        url: String,
    },
    Off,
}

pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";
pub const APPLICATION_ID: &str = "troupe";
/// Entries waiting for the logging thread before new ones are dropped.
const QUEUE_LEN: usize = 256;

type Job = Box<dyn FnOnce(&rerun::RecordingStream) + Send>;

/// A stage's handle on the run's recording.
pub struct Recorder {
    tx: Option<Sender<Job>>,
    thread: Option<JoinHandle<()>>,
    dropped: Arc<AtomicU64>,
    stage: String,
    /// The capture time of the frame being handled (its header's timestamp), for the
    /// `capture_time` timeline of what is logged about it.
    capture_ns: AtomicU64,
}

impl Recorder {
    pub fn open(sink: &RerunSink, recording_id: &str, stage: &str) -> Result<Self, String> {
        let builder = rerun::RecordingStreamBuilder::new(APPLICATION_ID).recording_id(recording_id);
        let stream = match sink {
            RerunSink::Off => None,
            RerunSink::Save { dir } => {
                std::fs::create_dir_all(dir)
                    .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
                let path = dir.join(format!("{stage}.rrd"));
                Some(
                    builder
                        .save(&path)
                        .map_err(|e| format!("cannot write {}: {e}", path.display()))?,
                )
            }
            RerunSink::Connect { url } => Some(
                builder
                    .connect_grpc_opts(url.clone())
                    .map_err(|e| format!("cannot connect to the Rerun viewer at {url}: {e}"))?,
            ),
        };
        let dropped = Arc::new(AtomicU64::new(0));
        let Some(stream) = stream else {
            return Ok(Self {
                tx: None,
                thread: None,
                dropped,
                stage: stage.into(),
                capture_ns: AtomicU64::new(0),
            });
        };
        let (tx, rx) = bounded::<Job>(QUEUE_LEN);
        let thread = std::thread::Builder::new()
            .name(format!("{stage}-rerun"))
            .spawn(move || {
                for job in rx {
                    job(&stream);
                }
                stream.flush_blocking().ok();
            })
            .map_err(|e| format!("cannot start the logging thread: {e}"))?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            dropped,
            stage: stage.into(),
            capture_ns: AtomicU64::new(0),
        })
    }

    /// Whether anything logged goes anywhere (skip expensive preparation when not).
    pub fn enabled(&self) -> bool {
        self.tx.is_some()
    }

    /// Queues `log` to run on the logging thread; never waits.
    pub fn log(&self, log: impl FnOnce(&rerun::RecordingStream) + Send + 'static) {
        if let Some(tx) = &self.tx {
            match tx.try_send(Box::new(log)) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Sets the capture time (nanoseconds since the Unix epoch, 0: unknown) of what
    /// [`Self::log_frame`] logs next; the stage runtime sets it from each frame's header.
    pub fn set_capture_time(&self, ns: u64) {
        self.capture_ns.store(ns, Ordering::Relaxed);
    }

    /// Like [`Self::log`], on the `frame` timeline at `key`'s frame index and on the
    /// `capture_time` timeline at the frame's capture time (when known).
    pub fn log_frame(
        &self,
        key: FrameKey,
        log: impl FnOnce(&rerun::RecordingStream) + Send + 'static,
    ) {
        let captured = self.capture_ns.load(Ordering::Relaxed);
        self.log(move |rec| {
            rec.set_time_sequence("frame", key.frame_index as i64);
            if captured > 0 {
                rec.set_timestamp_nanos_since_epoch("capture_time", captured as i64);
            } else {
                rec.disable_timeline("capture_time");
            }
            log(rec);
        });
    }

    /// Flushes and closes the recording; reports entries dropped because logging fell behind.
    pub fn close(mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
        let n = self.dropped.load(Ordering::Relaxed);
        if n > 0 {
            eprintln!(
                "warning: {}: {n} Rerun log entries were dropped because logging fell behind",
                self.stage
            );
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

/// A frame-sized `u8` label image (0 = background) as a half-transparent Rerun segmentation
/// image, the way every stage logs masks and part masks over `world/camera/image`.
pub fn segmentation_image(ids: Vec<u8>, size: [u32; 2]) -> rerun::SegmentationImage {
    rerun::SegmentationImage::new(
        ids,
        rerun::datatypes::ImageFormat::segmentation(size, rerun::datatypes::ChannelDatatype::U8),
    )
    .with_opacity(0.5)
}

/// Everyone's frame-sized masks (0 or 255) and part masks (region + 1) as two label images for
/// [`segmentation_image`]: person `i`'s pixels labelled `i + 1`, and each pixel's region + 1 (a
/// later person's over an earlier one's).
pub fn person_label_images<'a>(
    pixels: usize,
    persons: impl IntoIterator<Item = (&'a [u8], &'a [u8])>,
) -> (Vec<u8>, Vec<u8>) {
    let mut mask_ids = vec![0u8; pixels];
    let mut part_ids = vec![0u8; pixels];
    for (i, (mask, parts)) in persons.into_iter().enumerate() {
        for (j, (&m, &part)) in mask.iter().zip(parts).enumerate().take(pixels) {
            if m > 0 {
                mask_ids[j] = (i + 1) as u8;
            }
            if part > 0 {
                part_ids[j] = part;
            }
        }
    }
    (mask_ids, part_ids)
}

/// Logs [`person_label_images`]' two images over the camera image, at
/// `world/camera/image/masks` and `world/camera/image/part_masks`, with label 0 (background)
/// transparent.
pub fn log_person_masks(
    rec: &rerun::RecordingStream,
    size: [u32; 2],
    mask_ids: Vec<u8>,
    part_ids: Vec<u8>,
) {
    let image = "world/camera/image";
    // label 0 is the background: transparent, so that only the people are tinted
    let background = rerun::AnnotationContext::new([(0, "background", rerun::Rgba32::TRANSPARENT)]);
    for entity in ["masks", "part_masks"] {
        rec.log_static(format!("{image}/{entity}"), &background)
            .ok();
    }
    rec.log(
        format!("{image}/masks"),
        &segmentation_image(mask_ids, size),
    )
    .ok();
    rec.log(
        format!("{image}/part_masks"),
        &segmentation_image(part_ids, size),
    )
    .ok();
}

/// One person as a detector saw them, for [`log_person_2d`].
pub struct Person2d<'a> {
    /// Pixels: x0, y0, x1, y1.
    pub bbox: [f32; 4],
    pub label: String,
    /// Pixels and score.
    pub keypoints: &'a [[f32; 3]],
    /// Pairs of keypoint indices to join with lines (e.g. `troupe_nn::perception::COCO_SKELETON`).
    pub skeleton: &'a [(usize, usize)],
    /// Keypoints scored below this are not drawn, nor the lines that end on them.
    pub min_score: f32,
    pub color: [u8; 4],
}

/// Logs `person`'s box (labelled), keypoints and skeleton under `{base}/box`, `{base}/keypoints`
/// and `{base}/skeleton`: one look for the people of every stage.
pub fn log_person_2d(rec: &rerun::RecordingStream, base: &str, person: &Person2d<'_>) {
    let [r, g, b, a] = person.color;
    let colour = rerun::Color::from_unmultiplied_rgba(r, g, b, a);
    let [x0, y0, x1, y1] = person.bbox;
    rec.log(
        format!("{base}/box"),
        &rerun::Boxes2D::from_mins_and_sizes([[x0, y0]], [[x1 - x0, y1 - y0]])
            .with_colors([colour])
            .with_labels([person.label.as_str()]),
    )
    .ok();
    let kp = person.keypoints;
    let seen = |k: usize| kp.get(k).filter(|p| p[2] >= person.min_score);
    let points: Vec<[f32; 2]> = (0..kp.len())
        .filter_map(seen)
        .map(|p| [p[0], p[1]])
        .collect();
    rec.log(
        format!("{base}/keypoints"),
        &rerun::Points2D::new(points)
            .with_colors([colour])
            .with_radii([3.0]),
    )
    .ok();
    let lines: Vec<[[f32; 2]; 2]> = person
        .skeleton
        .iter()
        .filter_map(|&(a, b)| Some([seen(a)?, seen(b)?].map(|p| [p[0], p[1]])))
        .collect();
    rec.log(
        format!("{base}/skeleton"),
        &rerun::LineStrips2D::new(lines).with_colors([colour]),
    )
    .ok();
}
