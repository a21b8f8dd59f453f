//! `troupe-source`: reads images (one, a list, or folders) and sends them as a stream of Frames.

use std::process::ExitCode;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::anyhow;
use troupe_graph::recording::rerun;
use troupe_graph::stage;
use troupe_schemas::{Frame, FrameKey, FrameSchema};
use troupe_source::{decode_image, list_images, OnError, SourceConfig};

troupe_graph::stage_spec! {
    SPEC: "source", "reads PNG/JPEG images (files, lists, folders) and sends them as Frames with a pinhole camera";
    inputs: ;
    outputs: FRAMES: FrameSchema = "frames";
    paths: "paths";
}

fn main() -> ExitCode {
    stage::main(&SPEC, |stage, config: SourceConfig| {
        let ctx = &mut stage.ctx;
        config.check()?;
        let mut frame_index = 0u64;
        let mut skipped = 0usize;
        for entry in list_images(&config.paths) {
            if ctx.stopping() {
                break;
            }
            let decoded = entry.and_then(|path| decode_image(&path, &config).map(|d| (path, d)));
            let (path, decoded) = match decoded {
                Ok(x) => x,
                Err(e) if config.on_error == OnError::Skip => {
                    eprintln!("warning: skipping: {e}");
                    skipped += 1;
                    continue;
                }
                Err(e) => {
                    return Err(anyhow!(e)
                        .context("set `on_error = \"skip\"` to go on past unreadable images"))
                }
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
            let key = FrameKey {
                stream_id: config.stream_id,
                frame_index,
            };
            let timestamp_ns = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            let frame = Frame {
                info: decoded.info,
                pixels: &decoded.pixels,
                name: &name,
            };
            ctx.send(FRAMES, key, timestamp_ns, &frame)?;
            if ctx.recorder.enabled() {
                let info = decoded.info;
                let pixels = decoded.pixels;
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
                    rec.log(
                        "world/camera/image",
                        &rerun::Image::from_rgb24(pixels, [info.width, info.height]),
                    )
                    .ok();
                    rec.log("source/log", &rerun::TextLog::new(name)).ok();
                });
            }
            frame_index += 1;
        }
        if frame_index == 0 {
            eprintln!("warning: no image could be read ({skipped} skipped); the stream is empty");
        }
        Ok(())
    })
}
