//! Videos through the real source stage: ffmpeg (the one set-up puts into `.venv`) decodes, frames
//! carry their stream times, a damaged file ends its stream with the frames before the damage
//! written, and a URL that cannot be opened fails naming it.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

/// The ffmpeg the source itself would use; set-up (`tools/python-env.sh`) installs it.
fn ffmpeg() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    troupe_source::video::find_ffmpeg(
        None,
        std::env::var_os(troupe_source::video::FFMPEG_ENV),
        &[root],
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

/// `n` frames of 96x64 at 10 frames/s, a bright square moving right one step a frame, as an mp4
/// (MPEG-4 part 2, index at the front, so that a cut file still opens).
fn make_video(dir: &Path, n: u32) -> PathBuf {
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..n {
        image::RgbImage::from_fn(96, 64, |x, y| {
            let inside = (x / 8 == i % 12) && (24..40).contains(&y);
            image::Rgb(if inside {
                [250, 250, 250]
            } else {
                [20, 40, 60]
            })
        })
        .save(frames.join(format!("f{i:03}.png")))
        .unwrap();
    }
    let video = dir.join("clip.mp4");
    let out = Command::new(ffmpeg())
        .args([
            "-hide_banner",
            "-loglevel",
            "error",
            "-y",
            "-framerate",
            "10",
            "-i",
        ])
        .arg(frames.join("f%03d.png"))
        .args([
            "-c:v",
            "mpeg4",
            "-q:v",
            "2",
            "-g",
            "1",
            "-movflags",
            "+faststart",
        ])
        .args(["-pix_fmt", "yuv420p"])
        .arg(&video)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&frames).unwrap();
    video
}

fn graph(dir: &Path, paths: &[&str], extra: &str) -> PathBuf {
    let list: Vec<String> = paths.iter().map(|p| format!("{p:?}")).collect();
    write_graph(
        dir,
        "g.toml",
        &format!(
            "[[stage]]\nid = \"source\"\nexec = \"troupe-source\"\n\
             config = {{ paths = [{}] {extra} }}\n\n\
             [[stage]]\nid = \"export\"\nexec = \"troupe-export\"\ninputs.frames = \"source.frames\"\n",
            list.join(", ")
        ),
    )
}

fn scenes(out: &Path) -> Vec<serde_json::Value> {
    let mut v = Vec::new();
    for i in 0.. {
        let p = out.join(format!("scenes/frame_{i:06}/scene.json"));
        let Ok(text) = std::fs::read_to_string(&p) else {
            break;
        };
        v.push(serde_json::from_str(&text).unwrap());
    }
    v
}

#[test]
fn a_video_file_is_decoded_frame_by_frame_with_its_times_and_camera() {
    let dir = temp();
    let video = make_video(dir.path(), 12);
    let g = graph(dir.path(), &[video.to_str().unwrap()], ", fov_deg = 90");
    let out = dir.path().join("out");
    let r = run_graph_file(&g, &out, &[]);
    assert!(r.status.success(), "{}", r.stderr);
    let s = scenes(&out);
    assert_eq!(s.len(), 12, "{}", r.stderr);
    for (i, j) in s.iter().enumerate() {
        assert_eq!(j["camera"]["width"], 96);
        assert_eq!(j["camera"]["height"], 64);
        // 90 degrees across the larger side: fx = 48 / tan 45
        assert!((j["camera"]["fx"].as_f64().unwrap() - 48.0).abs() < 1e-3);
        let t = j["time_s"].as_f64().unwrap();
        assert!((t - i as f64 * 0.1).abs() < 1e-6, "frame {i}: {t}");
        assert_eq!(j["source"], format!("{}#{i}", video.display()));
    }
    // the pixels are the video's: in frame 5 the square is at x 40-47, and nowhere else
    let options = troupe_source::video::VideoOptions {
        ffmpeg: ffmpeg(),
        max_side: 0,
        stall_timeout: std::time::Duration::from_secs(10),
        start_s: 0.0,
        duration_s: 0.0,
    };
    let mut reader = troupe_source::video::VideoReader::open(&video, &options).unwrap();
    let mut frame = None;
    for _ in 0..6 {
        frame = reader.next_frame().unwrap();
    }
    let f = frame.unwrap();
    assert_eq!((f.width, f.height), (96, 64));
    let at = |x: usize, y: usize| f.pixels[(y * 96 + x) * 3];
    assert!(at(43, 32) > 200 && at(20, 32) < 60 && at(43, 10) < 60);
    drop(reader);

    // two videos in one source: one stream, indices and times continue
    let g = graph(
        dir.path(),
        &[video.to_str().unwrap(), video.to_str().unwrap()],
        "",
    );
    let out2 = dir.path().join("out2");
    let r = run_graph_file(&g, &out2, &[]);
    assert!(r.status.success(), "{}", r.stderr);
    let s = scenes(&out2);
    assert_eq!(s.len(), 24);
    let t12 = s[12]["time_s"].as_f64().unwrap();
    assert!((t12 - 1.2).abs() < 1e-6, "{t12}");
}

#[test]
fn a_damaged_video_ends_its_stream_with_the_frames_before_the_damage() {
    let dir = temp();
    let video = make_video(dir.path(), 40);
    let bytes = std::fs::read(&video).unwrap();
    let cut = dir.path().join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let g = graph(dir.path(), &[cut.to_str().unwrap()], "");
    let out = dir.path().join("out");
    let r = run_graph_file(&g, &out, &[]);
    assert!(r.status.success(), "{}", r.stderr);
    assert_logged(&r, &["cut.mp4: decoding stopped after frame"]);
    let n = scenes(&out).len();
    assert!((10..40).contains(&n), "{n} frames written: {}", r.stderr);
    assert_cleaned_up(&r, &out);
}

#[test]
fn a_stream_that_cannot_be_opened_fails_naming_it() {
    let dir = temp();
    // port 9 (discard) on the loopback: nothing listens, the connection is refused at once
    let url = "rtsp://127.0.0.1:9/camera";
    let g = graph(dir.path(), &[url], "");
    let r = run_graph_file(&g, &dir.path().join("out"), &[]);
    assert_failed(
        &r,
        &["stage `source` failed", url, "cannot be opened as a video"],
    );
    // not a video at all, under a video's name
    let fake = dir.path().join("fake.mp4");
    std::fs::write(&fake, b"this is text").unwrap();
    let g = graph(dir.path(), &[fake.to_str().unwrap()], "");
    let r = run_graph_file(&g, &dir.path().join("out2"), &[]);
    assert_failed(&r, &["fake.mp4: cannot be opened as a video"]);
}

#[test]
fn a_live_stream_that_stalls_is_reported_and_ends_not_waited_on() {
    let dir = temp();
    // 20 s of stream: more than ffmpeg probes (5 s) before its first frame
    let video = make_video(dir.path(), 200);
    // the same frames as an MPEG transport stream, which a live feed would send
    let ts = dir.path().join("clip.ts");
    let o = Command::new(ffmpeg())
        .args(["-hide_banner", "-loglevel", "error", "-y", "-i"])
        .arg(&video)
        .args(["-c:v", "mpeg4", "-q:v", "2", "-g", "10", "-f", "mpegts"])
        .arg(&ts)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&ts).unwrap();
    // a named pipe that delivers the first half, then nothing while held open
    let live = dir.path().join("live.ts");
    let c = std::ffi::CString::new(live.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let writer = {
        let live = live.clone();
        std::thread::spawn(move || {
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new().write(true).open(&live).unwrap();
            f.write_all(&bytes[..bytes.len() / 2 / 188 * 188]).unwrap();
            std::thread::sleep(std::time::Duration::from_secs(5));
        })
    };
    let g = graph(
        dir.path(),
        &[live.to_str().unwrap()],
        ", stall_timeout_s = 1",
    );
    let out = dir.path().join("out");
    let started = std::time::Instant::now();
    let r = run_graph_file(&g, &out, &[]);
    let took = started.elapsed().as_secs_f32();
    assert!(r.status.success(), "{}", r.stderr);
    assert_logged(
        &r,
        &[
            "live.ts: no frame for 1 s after frame",
            "the stream stalled",
        ],
    );
    let n = scenes(&out).len();
    assert!((20..200).contains(&n), "{n} frames: {}", r.stderr);
    assert!(took < 4.0, "the run waited {took:.1} s on a stalled stream");
    writer.join().unwrap();
    assert_cleaned_up(&r, &out);
}

#[test]
fn a_video_s_camera_comes_from_the_file_beside_it() {
    let dir = temp();
    let video = make_video(dir.path(), 3);
    std::fs::write(
        dir.path().join("camera.json"),
        r#"{"fx": 80, "fy": 81, "cx": 47.5, "cy": 31.5, "width": 96, "height": 64}"#,
    )
    .unwrap();
    // downscaled to 48 pixels wide: the camera scales with the frames
    let g = graph(
        dir.path(),
        &[video.to_str().unwrap()],
        ", intrinsics_file = \"camera.json\", max_side = 48",
    );
    let out = dir.path().join("out");
    let r = run_graph_file(&g, &out, &[]);
    assert!(r.status.success(), "{}", r.stderr);
    let s = scenes(&out);
    assert_eq!(s.len(), 3);
    let cam = &s[2]["camera"];
    assert_eq!(
        (cam["width"].as_u64(), cam["height"].as_u64()),
        (Some(48), Some(32))
    );
    assert!((cam["fx"].as_f64().unwrap() - 40.0).abs() < 1e-4, "{cam}");
    assert!((cam["cy"].as_f64().unwrap() - 15.75).abs() < 1e-4, "{cam}");
}
