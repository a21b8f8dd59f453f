//! Video files, cameras and network streams, decoded by an `ffmpeg` subprocess that pipes raw RGB
//! frames (PPM) on its stdout and each frame's presentation time (its `showinfo` filter) on stderr.
//!
//! Why a subprocess: ffmpeg reads every container, codec and protocol a user may have, and the
//! static build in PyPI `imageio-ffmpeg` (installed into `.venv` by set-up) needs no system
//! libraries; a crate binding libav would tie the build to the system's ffmpeg version.

use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{bounded, unbounded, Receiver, RecvTimeoutError};

/// The environment variable that names the ffmpeg executable, before the `.venv` and `PATH`.
pub const FFMPEG_ENV: &str = "TROUPE_FFMPEG";

/// File extensions read as videos (anything ffmpeg can open is read if named by URL or device).
pub const VIDEO_EXTENSIONS: [&str; 8] = ["mp4", "m4v", "mov", "mkv", "webm", "avi", "mpg", "ts"];

/// Whether `input` is a video: a URL (`rtsp://`, `udp://`, `http://`, ...), a camera device
/// (`/dev/video*`) or a file with a video extension.
pub fn is_video(input: &Path) -> bool {
    is_url(input) || is_camera(input) || has_video_extension(input)
}

pub fn is_url(input: &Path) -> bool {
    input.to_str().is_some_and(|s| s.contains("://"))
}

fn is_camera(input: &Path) -> bool {
    input.to_str().is_some_and(|s| s.starts_with("/dev/video"))
}

pub fn has_video_extension(input: &Path) -> bool {
    input
        .extension()
        .is_some_and(|x| VIDEO_EXTENSIONS.contains(&x.to_string_lossy().to_lowercase().as_str()))
}

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("ffmpeg, which reads videos, is not installed: run tools/setup.sh (it puts PyPI imageio-ffmpeg into .venv), install Debian's `ffmpeg`, or name one with `ffmpeg = \"...\"` in the source config or {FFMPEG_ENV}")]
    NoFfmpeg,
    #[error("{FFMPEG_ENV}={0}: no such file")]
    FfmpegEnvMissing(PathBuf),
    #[error("cannot start ffmpeg ({ffmpeg}): {why}")]
    Spawn { ffmpeg: PathBuf, why: String },
    #[error("{input}: cannot be opened as a video: {why}")]
    Open { input: String, why: String },
    #[error("{input}: no frame for {seconds} s {after}: the stream stalled and ends here (raise `stall_timeout_s` for a slow stream)")]
    Stalled {
        input: String,
        seconds: f32,
        after: String,
    },
    #[error("{input}: decoding stopped after frame {frames} ({time:.3} s into the stream): {why}")]
    Damaged {
        input: String,
        frames: u64,
        time: f64,
        why: String,
    },
    #[error("{input}: ffmpeg's output is not a PPM frame: {why}")]
    Pipe { input: String, why: String },
}

/// Where ffmpeg is: `configured` (the source config's `ffmpeg`), else `TROUPE_FFMPEG`, else the
/// `imageio-ffmpeg` binary in a `.venv` of one of `roots` or their ancestors, else `ffmpeg` on
/// `PATH`.
pub fn find_ffmpeg(
    configured: Option<&Path>,
    env_value: Option<OsString>,
    roots: &[PathBuf],
) -> Result<PathBuf, VideoError> {
    if let Some(p) = configured {
        return Ok(p.to_path_buf());
    }
    if let Some(v) = env_value.filter(|v| !v.is_empty()) {
        let p = PathBuf::from(v);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(VideoError::FfmpegEnvMissing(p))
        };
    }
    for root in roots {
        for dir in root.ancestors() {
            if let Some(p) = venv_ffmpeg(&dir.join(".venv")) {
                return Ok(p);
            }
        }
    }
    if let Some(path) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&path) {
            let p = dir.join("ffmpeg");
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    Err(VideoError::NoFfmpeg)
}

/// `.venv/lib/python3*/site-packages/imageio_ffmpeg/binaries/ffmpeg-*`, if there is one.
fn venv_ffmpeg(venv: &Path) -> Option<PathBuf> {
    let mut found = Vec::new();
    for python in std::fs::read_dir(venv.join("lib")).ok()?.flatten() {
        let bin = python
            .path()
            .join("site-packages")
            .join("imageio_ffmpeg")
            .join("binaries");
        let Ok(entries) = std::fs::read_dir(&bin) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("ffmpeg") && !name.ends_with(".md") && p.is_file() {
                found.push(p);
            }
        }
    }
    found.sort();
    found.pop()
}

/// What the source asks of the decoder.
#[derive(Debug, Clone)]
pub struct VideoOptions {
    pub ffmpeg: PathBuf,
    /// The larger side of the frames is at most this (0: as stored); never upscaled.
    pub max_side: u32,
    /// Longest wait for the next frame before the stream counts as stalled.
    pub stall_timeout: Duration,
    /// Where to start and how much to read, seconds (0: from the start, to the end).
    pub start_s: f64,
    pub duration_s: f64,
}

/// One decoded frame.
#[derive(Debug)]
pub struct VideoFrame {
    /// RGB8, row-major, `width * height * 3` bytes.
    pub pixels: Vec<u8>,
    pub width: u32,
    pub height: u32,
    /// The size of the frame as stored in the stream, before `max_side`.
    pub stored_width: u32,
    pub stored_height: u32,
    /// Presentation time within the stream (the file, whatever `start_s`), seconds.
    pub time_s: f64,
}

/// A frame as ffmpeg's pipe gives it: width, height, RGB8 pixels.
type RawFrame = (u32, u32, Vec<u8>);

/// Per-frame facts from ffmpeg's `showinfo` lines.
#[derive(Debug, Clone, Copy)]
struct FrameFacts {
    time_s: f64,
    width: u32,
    height: u32,
}

/// A running ffmpeg decoding one input. Frames are decoded ahead by at most two; dropping the
/// reader stops ffmpeg.
pub struct VideoReader {
    input: String,
    child: Child,
    frames: Receiver<Result<RawFrame, String>>,
    facts: Receiver<FrameFacts>,
    errors: Arc<Mutex<Vec<String>>>,
    /// The input's duration (seconds) and frame rate, from ffmpeg's description of it.
    length: Arc<Mutex<(Option<f64>, Option<f64>)>>,
    log_thread: Option<std::thread::JoinHandle<()>>,
    duration_s: f64,
    stall_timeout: Duration,
    /// ffmpeg's times start at 0 after a seek: this is added back.
    start_s: f64,
    read: u64,
    last_time: f64,
    done: bool,
}

impl VideoReader {
    pub fn open(input: &Path, options: &VideoOptions) -> Result<Self, VideoError> {
        let input_text = input.to_string_lossy().into_owned();
        let mut cmd = Command::new(&options.ffmpeg);
        cmd.args(["-hide_banner", "-nostdin", "-nostats", "-xerror"])
            .args(["-loglevel", "level+info"]);
        if is_camera(input) {
            cmd.args(["-f", "v4l2"]);
        }
        if is_camera(input) || is_url(input) {
            // live: no input buffering, and 0.5 s of probing instead of ffmpeg's 5 s, which would
            // all be latency
            cmd.args(["-fflags", "nobuffer", "-flags", "low_delay"])
                .args(["-probesize", "1000000", "-analyzeduration", "500000"]);
        }
        if options.start_s > 0.0 {
            cmd.arg("-ss").arg(format!("{}", options.start_s));
        }
        if options.duration_s > 0.0 {
            cmd.arg("-t").arg(format!("{}", options.duration_s));
        }
        let scale = if options.max_side > 0 {
            let m = options.max_side;
            // fit into min(stored, max_side) on both sides, keeping the aspect: never upscales
            format!(",scale='min(iw,{m})':'min(ih,{m})':force_original_aspect_ratio=decrease")
        } else {
            String::new()
        };
        cmd.arg("-i")
            .arg(input)
            .args(["-map", "0:v:0", "-an", "-sn", "-dn"])
            .arg("-vf")
            .arg(format!("showinfo=checksum=0{scale}"))
            .args([
                "-fps_mode",
                "passthrough",
                "-c:v",
                "ppm",
                "-f",
                "image2pipe",
                "pipe:1",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // ffmpeg dies with the source, whatever ends it
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
        }
        let mut child = cmd.spawn().map_err(|e| VideoError::Spawn {
            ffmpeg: options.ffmpeg.clone(),
            why: e.to_string(),
        })?;
        let stdout = child.stdout.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        let (frame_tx, frames) = bounded(2);
        std::thread::spawn(move || read_frames(stdout, |f| frame_tx.send(f).is_ok()));
        let (facts_tx, facts) = unbounded();
        let errors = Arc::new(Mutex::new(Vec::new()));
        let length = Arc::new(Mutex::new((None, None)));
        let (errors_w, length_w) = (errors.clone(), length.clone());
        let log_thread = std::thread::spawn(move || read_log(stderr, facts_tx, errors_w, length_w));
        Ok(Self {
            input: input_text,
            child,
            frames,
            facts,
            errors,
            length,
            log_thread: Some(log_thread),
            duration_s: options.duration_s,
            stall_timeout: options.stall_timeout,
            start_s: options.start_s,
            read: 0,
            last_time: 0.0,
            done: false,
        })
    }

    /// Frames read so far.
    pub fn frames_read(&self) -> u64 {
        self.read
    }

    /// How many frames this input will give, estimated from its duration and frame rate as ffmpeg
    /// describes them (known once the first frame is read; `None` for a live stream).
    pub fn expected_frames(&self) -> Option<u64> {
        let (duration, fps) = *self.length.lock().ok()?;
        let mut seconds = duration? - self.start_s;
        if self.duration_s > 0.0 {
            seconds = seconds.min(self.duration_s);
        }
        Some((seconds.max(0.0) * fps?).round() as u64)
    }

    /// The next frame; `Ok(None)` at the end of the stream. A stream that cannot be opened, stalls,
    /// or is damaged part way is an error; after it, `next` returns `Ok(None)`.
    pub fn next_frame(&mut self) -> Result<Option<VideoFrame>, VideoError> {
        if self.done {
            return Ok(None);
        }
        let got = self.frames.recv_timeout(self.stall_timeout);
        let (width, height, pixels) = match got {
            Ok(Ok(f)) => f,
            Ok(Err(why)) => {
                self.finish();
                return Err(VideoError::Pipe {
                    input: self.input.clone(),
                    why,
                });
            }
            Err(RecvTimeoutError::Timeout) => {
                self.finish();
                let seconds = self.stall_timeout.as_secs_f32();
                return Err(match self.read {
                    0 => VideoError::Open {
                        input: self.input.clone(),
                        why: format!("no frame came within {seconds} s of opening it (raise `stall_timeout_s` for a slow stream)"),
                    },
                    n => VideoError::Stalled {
                        input: self.input.clone(),
                        seconds,
                        after: format!("after frame {} ({:.3} s)", n - 1, self.last_time),
                    },
                });
            }
            Err(RecvTimeoutError::Disconnected) => {
                // ffmpeg closed its output: the end, or a failure
                let status = self.child.wait().ok();
                self.done = true;
                let ok = status.is_some_and(|s| s.success());
                // ffmpeg has exited, so its log ends: read its last lines
                if let Some(t) = self.log_thread.take() {
                    t.join().ok();
                }
                let why = self.error_summary(status);
                return match (ok, self.read) {
                    (true, _) => Ok(None),
                    (false, 0) => Err(VideoError::Open {
                        input: self.input.clone(),
                        why,
                    }),
                    (false, n) => Err(VideoError::Damaged {
                        input: self.input.clone(),
                        frames: n - 1,
                        time: self.last_time,
                        why,
                    }),
                };
            }
        };
        // showinfo prints a frame's line before the frame reaches the encoder, so it is there or
        // about to be
        let facts = self.facts.recv_timeout(Duration::from_secs(2)).ok();
        let time_s = facts.map_or(self.last_time, |f| f.time_s + self.start_s);
        self.last_time = time_s;
        self.read += 1;
        Ok(Some(VideoFrame {
            pixels,
            width,
            height,
            stored_width: facts.map_or(width, |f| f.width),
            stored_height: facts.map_or(height, |f| f.height),
            time_s,
        }))
    }

    fn error_summary(&self, status: Option<std::process::ExitStatus>) -> String {
        let errors = self.errors.lock().map(|e| e.clone()).unwrap_or_default();
        // ffmpeg's first errors name the cause; its shutdown lines repeat it
        let shutdown = [
            "Task finished",
            "Terminating thread",
            "Error opening input files",
        ];
        let lines: Vec<&str> = errors
            .iter()
            .map(String::as_str)
            .filter(|l| !shutdown.iter().any(|s| l.starts_with(s)))
            .take(2)
            .collect();
        if lines.is_empty() {
            match status {
                Some(s) => format!("ffmpeg ended with {s}"),
                None => "ffmpeg ended".into(),
            }
        } else {
            lines.join("; ")
        }
    }

    fn finish(&mut self) {
        self.done = true;
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

impl Drop for VideoReader {
    fn drop(&mut self) {
        if !self.done {
            self.finish();
        }
    }
}

/// Reads PPM (P6, maxval 255) frames back to back until EOF, handing each to `send`; stops when
/// `send` returns false.
fn read_frames(stdout: ChildStdout, mut send: impl FnMut(Result<RawFrame, String>) -> bool) {
    let mut r = BufReader::with_capacity(1 << 20, stdout);
    loop {
        match read_ppm(&mut r) {
            Ok(Some(frame)) => {
                if !send(Ok(frame)) {
                    return;
                }
            }
            Ok(None) => return,
            Err(why) => {
                send(Err(why));
                return;
            }
        }
    }
}

/// One PPM frame, `None` at a clean EOF (before its first byte).
fn read_ppm(r: &mut impl BufRead) -> Result<Option<RawFrame>, String> {
    if r.fill_buf().map_err(|e| e.to_string())?.is_empty() {
        return Ok(None);
    }
    let mut fields = [0u32; 3];
    let mut magic = [0u8; 2];
    r.read_exact(&mut magic).map_err(|e| e.to_string())?;
    if &magic != b"P6" {
        return Err(format!("starts with {magic:?}, not P6"));
    }
    for f in &mut fields {
        *f = read_header_number(r)?;
    }
    let [w, h, maxval] = fields;
    if maxval != 255 || w == 0 || h == 0 {
        return Err(format!("{w}x{h}, maxval {maxval}: not an RGB8 frame"));
    }
    let mut pixels = vec![0u8; w as usize * h as usize * 3];
    // EOF inside a frame: ffmpeg was stopped mid-write; the frame is incomplete and dropped
    if r.read_exact(&mut pixels).is_err() {
        return Ok(None);
    }
    Ok(Some((w, h, pixels)))
}

/// A decimal number of a PPM header, after whitespace, consuming the one whitespace after it.
fn read_header_number(r: &mut impl BufRead) -> Result<u32, String> {
    let mut byte = [0u8; 1];
    let mut value: Option<u32> = None;
    loop {
        r.read_exact(&mut byte).map_err(|e| e.to_string())?;
        match byte[0] {
            b'0'..=b'9' => {
                let d = (byte[0] - b'0') as u32;
                value = Some(
                    value
                        .unwrap_or(0)
                        .checked_mul(10)
                        .and_then(|v| v.checked_add(d))
                        .ok_or("header number overflows")?,
                );
            }
            b' ' | b'\n' | b'\r' | b'\t' => {
                if let Some(v) = value {
                    return Ok(v);
                }
            }
            other => return Err(format!("unexpected byte {other} in the header")),
        }
    }
}

/// Reads ffmpeg's log: frame facts from `showinfo` lines, and the error lines.
fn read_log(
    stderr: ChildStderr,
    facts: crossbeam_channel::Sender<FrameFacts>,
    errors: Arc<Mutex<Vec<String>>>,
    length: Arc<Mutex<(Option<f64>, Option<f64>)>>,
) {
    let r = BufReader::new(stderr);
    for line in r.split(b'\n').map_while(Result::ok) {
        let line = String::from_utf8_lossy(&line);
        if let Some(f) = parse_showinfo(&line) {
            facts.send(f).ok();
        } else if let Some(d) = parse_duration(&line) {
            if let Ok(mut l) = length.lock() {
                l.0 = l.0.or(Some(d));
            }
        } else if let Some(fps) = parse_video_fps(&line) {
            // the first video stream described is the input's (the output's come after)
            if let Ok(mut l) = length.lock() {
                l.1 = l.1.or(Some(fps));
            }
        } else if let Some(at) = line.find("[error] ").or_else(|| line.find("[fatal] ")) {
            if let Ok(mut e) = errors.lock() {
                if e.len() < 64 {
                    e.push(line[at + 8..].trim().to_string());
                }
            }
        }
    }
}

/// `  Duration: 00:00:07.73, start: 0.000000, ...` -> 7.73 s (`None` for `N/A`, a live stream).
fn parse_duration(line: &str) -> Option<f64> {
    let at = line.find("Duration: ")? + "Duration: ".len();
    let hms = line[at..].split(',').next()?.trim();
    let mut parts = hms.split(':');
    let (h, m, s) = (parts.next()?, parts.next()?, parts.next()?);
    Some(h.parse::<f64>().ok()? * 3600.0 + m.parse::<f64>().ok()? * 60.0 + s.parse::<f64>().ok()?)
}

/// `  Stream #0:0...: Video: vp9 ..., 1768x994, 4007 kb/s, 30 fps, 30 tbr, ...` -> 30.
fn parse_video_fps(line: &str) -> Option<f64> {
    if !line.contains("Stream #") || !line.contains(": Video: ") {
        return None;
    }
    line.split(", ")
        .find_map(|part| part.strip_suffix(" fps"))
        .and_then(|v| v.trim().parse().ok())
}

/// `[Parsed_showinfo_0 @ 0x..] [info] n:   0 pts:      0 pts_time:0.0333 ... s:1768x994 ...`
fn parse_showinfo(line: &str) -> Option<FrameFacts> {
    if !line.contains("showinfo") || !line.contains(" n:") {
        return None;
    }
    let value = |key: &str| -> Option<&str> {
        let at = line.find(key)? + key.len();
        line[at..].split_whitespace().next()
    };
    let time_s: f64 = value(" pts_time:")?.parse().ok()?;
    let (w, h) = value(" s:")?.split_once('x')?;
    Some(FrameFacts {
        time_s,
        width: w.parse().ok()?,
        height: h.parse().ok()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines_give_time_and_stored_size() {
        let l = "[Parsed_showinfo_0 @ 0x7f] [info] n:  12 pts:   6144 pts_time:0.4       duration:    512 duration_time:0.0333333 fmt:yuv420p cl:unspecified sar:0/1 s:1768x994 i:P iskey:0 type:P ";
        let f = parse_showinfo(l).unwrap();
        assert_eq!((f.time_s, f.width, f.height), (0.4, 1768, 994));
        assert!(
            parse_showinfo("[Parsed_showinfo_0 @ 0x7f] [info] config in time_base: 1/15360")
                .is_none()
        );
        assert!(parse_showinfo("[info] Stream #0:0 -> #0:0").is_none());
    }

    #[test]
    fn duration_and_frame_rate_come_from_ffmpeg_s_description() {
        let d = "[info]   Duration: 00:01:07.50, start: 0.000000, bitrate: 4105 kb/s";
        assert_eq!(parse_duration(d), Some(67.5));
        assert_eq!(
            parse_duration("[info]   Duration: N/A, start: 1.4, bitrate: N/A"),
            None
        );
        let v = "[info]   Stream #0:0[0x1](und): Video: vp9 (Profile 0) (vp09 / 0x39307076), yuv420p(tv, bt709), 1768x994, 4007 kb/s, 29.97 fps, 30 tbr, 15360 tbn (default)";
        assert_eq!(parse_video_fps(v), Some(29.97));
        assert_eq!(
            parse_video_fps("[info]   Stream #0:1: Audio: aac, 44100 Hz"),
            None
        );
    }

    #[test]
    fn ppm_frames_are_read_back_to_back_and_a_cut_frame_is_dropped() {
        let mut bytes = b"P6\n2 1\n255\n".to_vec();
        bytes.extend([1, 2, 3, 4, 5, 6]);
        bytes.extend(b"P6 1 1 255\n");
        bytes.extend([7, 8, 9]);
        bytes.extend(b"P6\n2 2\n255\n");
        bytes.extend([0; 5]);
        let mut r = BufReader::new(&bytes[..]);
        assert_eq!(
            read_ppm(&mut r).unwrap(),
            Some((2, 1, vec![1, 2, 3, 4, 5, 6]))
        );
        assert_eq!(read_ppm(&mut r).unwrap(), Some((1, 1, vec![7, 8, 9])));
        assert_eq!(read_ppm(&mut r).unwrap(), None);
        let mut bad = BufReader::new(&b"GIF89a"[..]);
        assert!(read_ppm(&mut bad).unwrap_err().contains("not P6"));
    }

    #[test]
    fn inputs_are_told_apart() {
        for v in [
            "a/b.mp4",
            "c.MKV",
            "rtsp://cam/1",
            "udp://0.0.0.0:5000",
            "/dev/video0",
        ] {
            assert!(is_video(Path::new(v)), "{v}");
        }
        for i in ["a.png", "b.jpeg", "folder"] {
            assert!(!is_video(Path::new(i)), "{i}");
        }
    }
}
