//! `troupe-source`: reads images (one, a list, or folders), videos, cameras and stream URLs, and
//! sends them as one stream of Frames.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::anyhow;
use troupe_graph::recording::rerun;
use troupe_graph::stage::{self, Context};
use troupe_schemas::{Frame, FrameInfo, FrameKey, FrameSchema};
use troupe_source::video::{self, VideoError, VideoOptions, VideoReader};
use troupe_source::{decode_image, frame_camera, list_inputs, OnError, SourceConfig};

troupe_graph::stage_spec! {
    SPEC: "source", "reads images (PNG/JPEG files, lists, folders), videos, cameras and stream URLs and sends them as Frames with a pinhole camera";
    inputs: ;
    outputs: FRAMES: FrameSchema = "frames";
    paths: "paths", "ffmpeg";
}

/// How a frame's image goes into the recording: stills as they are; a video's frames as JPEG, or a
/// few seconds of 1080p video would take gigabytes.
#[derive(Debug, Clone, Copy)]
enum Logged {
    Raw,
    Jpeg,
}

const JPEG_QUALITY: u8 = 85;

/// The stream being sent: the next frame's index and time.
struct Stream {
    stream_id: u32,
    frame_index: u64,
    next_time_ns: i64,
    frame_period_ns: i64,
}

impl Stream {
    fn send(
        &mut self,
        ctx: &mut Context,
        mut info: FrameInfo,
        pixels: Vec<u8>,
        name: String,
        logged_as: Logged,
    ) -> anyhow::Result<()> {
        let key = FrameKey {
            stream_id: self.stream_id,
            frame_index: self.frame_index,
        };
        info.time_ns = self.next_time_ns;
        let timestamp_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        let frame = Frame {
            info,
            pixels: &pixels,
            name: &name,
        };
        ctx.send(FRAMES, key, timestamp_ns, &frame)?;
        if ctx.recorder.enabled() {
            ctx.recorder.set_capture_time(timestamp_ns);
            ctx.recorder.log_frame(key, move |rec| {
                let cam = info.camera;
                rec.log_static("world", &rerun::ViewCoordinates::RDF()).ok();
                rec.log(
                    "world/camera",
                    &rerun::Pinhole::from_focal_length_and_resolution(
                        [cam.fx, cam.fy],
                        [info.width as f32, info.height as f32],
                    )
                    .with_principal_point([cam.cx, cam.cy]),
                )
                .ok();
                let image = "world/camera/image";
                match logged_as {
                    Logged::Raw => {
                        rec.log(
                            image,
                            &rerun::Image::from_rgb24(pixels, [info.width, info.height]),
                        )
                        .ok();
                    }
                    Logged::Jpeg => {
                        let mut jpeg = Vec::new();
                        let encoded = jpeg_encoder::Encoder::new(&mut jpeg, JPEG_QUALITY).encode(
                            &pixels,
                            info.width as u16,
                            info.height as u16,
                            jpeg_encoder::ColorType::Rgb,
                        );
                        if encoded.is_ok() {
                            rec.log(
                                image,
                                &rerun::EncodedImage::from_file_contents(jpeg)
                                    .with_media_type(rerun::MediaType::JPEG),
                            )
                            .ok();
                        }
                    }
                }
                rec.log("source/log", &rerun::TextLog::new(name)).ok();
            });
        }
        self.frame_index += 1;
        self.next_time_ns += self.frame_period_ns;
        Ok(())
    }
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: SourceConfig| {
        let ctx = &mut stage.ctx;
        config.check()?;
        let mut stream = Stream {
            stream_id: config.stream_id,
            frame_index: 0,
            next_time_ns: 0,
            frame_period_ns: (1e9 / config.frame_rate as f64).round() as i64,
        };
        let mut skipped = 0usize;
        let inputs = list_inputs(&config.paths);
        // frames expected in all, for the launcher's ETA: one per image, a video's once it is open
        let mut expected = inputs
            .iter()
            .filter(|e| e.as_ref().is_ok_and(|p| !video::is_video(p)))
            .count() as u64;
        let unknown_length = inputs
            .iter()
            .any(|e| e.as_ref().is_ok_and(|p| video::is_video(p)));
        if !unknown_length {
            ctx.expect_frames(expected);
        }
        let skip = |e: &dyn std::fmt::Display, skipped: &mut usize| {
            eprintln!("warning: skipping: {e}");
            *skipped += 1;
        };
        for entry in inputs {
            if ctx.stopping() {
                break;
            }
            let path = match entry {
                Ok(p) => p,
                Err(e) if config.on_error == OnError::Skip => {
                    skip(&e, &mut skipped);
                    continue;
                }
                Err(e) => return Err(anyhow!(e).context(SKIP_HINT)),
            };
            if video::is_video(&path) {
                let Err(e) = send_video(ctx, &config, &path, &mut stream, &mut expected) else {
                    continue;
                };
                match e.downcast_ref::<VideoError>() {
                    Some(v @ VideoError::Open { .. }) if config.on_error == OnError::Skip => {
                        skip(v, &mut skipped)
                    }
                    Some(VideoError::Open { .. }) => return Err(e.context(SKIP_HINT)),
                    // part of it was sent: that much stands, and its part of the stream ends here
                    Some(v @ (VideoError::Damaged { .. } | VideoError::Stalled { .. })) => {
                        eprintln!("warning: {v}");
                    }
                    _ => return Err(e),
                }
                continue;
            }
            let decoded = match decode_image(&path, &config) {
                Ok(d) => d,
                Err(e) if config.on_error == OnError::Skip => {
                    skip(&e, &mut skipped);
                    continue;
                }
                Err(e) => return Err(anyhow!(e).context(SKIP_HINT)),
            };
            if let Some((w, h)) = decoded.downscaled_from {
                eprintln!(
                    "info: {}: downscaled from {w}x{h} to {}x{} (max_side = {})",
                    path.display(),
                    decoded.info.width,
                    decoded.info.height,
                    config.max_side
                );
            }
            let name = path.to_string_lossy().into_owned();
            stream.send(ctx, decoded.info, decoded.pixels, name, Logged::Raw)?;
        }
        if stream.frame_index == 0 {
            eprintln!("warning: no frame could be read ({skipped} skipped); the stream is empty");
        }
        Ok(())
    })
}

const SKIP_HINT: &str = "set `on_error = \"skip\"` to go on past unreadable inputs";

/// Decodes one video, camera or URL and sends its frames; their times continue the stream's.
fn send_video(
    ctx: &mut Context,
    config: &SourceConfig,
    path: &Path,
    stream: &mut Stream,
    expected: &mut u64,
) -> anyhow::Result<()> {
    let roots: Vec<PathBuf> = [std::env::current_exe().ok(), std::env::current_dir().ok()]
        .into_iter()
        .flatten()
        .collect();
    let options = VideoOptions {
        ffmpeg: video::find_ffmpeg(
            config.ffmpeg.as_deref(),
            std::env::var_os(video::FFMPEG_ENV),
            &roots,
        )?,
        max_side: config.max_side,
        stall_timeout: Duration::from_secs_f32(config.stall_timeout_s),
        start_s: config.start_s,
        duration_s: config.duration_s,
    };
    let mut reader = VideoReader::open(path, &options)?;
    let start_ns = stream.next_time_ns;
    let mut camera = None;
    let mut last_time_ns = start_ns;
    let mut last_period_ns = stream.frame_period_ns;
    let display = path.to_string_lossy().into_owned();
    while !ctx.stopping() {
        let Some(f) = reader.next_frame()? else {
            break;
        };
        if reader.frames_read() == 1 {
            if let Some(n) = reader.expected_frames() {
                *expected += n;
                ctx.expect_frames(*expected);
            }
        }
        let size = (f.width, f.height);
        let stored = (f.stored_width, f.stored_height);
        let cam = match camera {
            Some((s, c)) if s == (stored, size) => c,
            _ => {
                let c = frame_camera(path, config, stored, size).map_err(|e| VideoError::Open {
                    input: display.clone(),
                    why: e.to_string(),
                })?;
                if stored != size && camera.is_none() {
                    eprintln!(
                        "info: {display}: downscaled from {}x{} to {}x{} (max_side = {})",
                        stored.0, stored.1, size.0, size.1, config.max_side
                    );
                }
                camera = Some(((stored, size), c));
                c
            }
        };
        let time_ns = start_ns + (f.time_s * 1e9).round() as i64;
        if reader.frames_read() > 1 && time_ns > last_time_ns {
            last_period_ns = time_ns - last_time_ns;
        }
        last_time_ns = time_ns;
        stream.next_time_ns = time_ns;
        let name = format!("{display}#{}", reader.frames_read() - 1);
        let info = FrameInfo::rgb8(f.width, f.height, cam);
        stream.send(ctx, info, f.pixels, name, Logged::Jpeg)?;
    }
    // the next input's times follow this one's last frame
    stream.next_time_ns = last_time_ns + last_period_ns;
    Ok(())
}
