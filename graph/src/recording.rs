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

    /// Like [`Self::log`], on the `frame` timeline at `key`'s frame index.
    pub fn log_frame(
        &self,
        key: FrameKey,
        log: impl FnOnce(&rerun::RecordingStream) + Send + 'static,
    ) {
        self.log(move |rec| {
            rec.set_time_sequence("frame", key.frame_index as i64);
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
