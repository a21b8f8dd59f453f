//! `troupe-synth` (`troupe synth`): writes synthetic scenes with ground truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use troupe_synth::output::write_scene;
use troupe_synth::scene::video::{Motions, VideoOptions};
use troupe_synth::scene::{Category, Generator, SynthOptions};

const USAGE: &str = "usage: troupe-synth --category single|occluded|interacting|close|three|all|contact --count N --seed S --out DIR
       [--size PIXELS (512)] [--model models/body/anny_notoes.safetensors] [--assets assets/makehuman]
       [--prior models/prior/pose_gmm.safetensors (the poses of the contact category)]
       [--split train|test (train): which loose garment designs people wear (test: the held-out family)]
       [--threads N (all cores): scenes generated at once; the output does not depend on it]
       troupe-synth --video --count N --seed S --out DIR [--frames F (90)] [--fps 30] [--size PIXELS (512)]
       [--split train|test (train): which motion clips play] [--motions assets/motions] [--threads N]
Writes DIR/<category>_<index>/ per scene (layout: docs/synth.md) and prints scenes per second.
`all` is the paper's five categories; `contact` (procedural contacts and hard negatives) is asked for by name.
With --video: DIR/video_<index>/frame_<k>/ (each a scene folder) and DIR/video_<index>/sequence.json.";

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let (mut cat, mut count, mut seed, mut out, mut size) = (None, 10u64, 0u64, None, 512u32);
    // the installation's files by default (troupe_schemas::home), the user's relative to here
    let mut model = troupe_schemas::home::resolve("models/body/anny_notoes.safetensors");
    let mut assets = troupe_schemas::home::resolve("assets/makehuman");
    let mut prior = troupe_schemas::home::resolve("models/prior/pose_gmm.safetensors");
    let mut threads: Option<usize> = None;
    let mut motions = troupe_schemas::home::resolve("assets/motions");
    let (mut video, mut frames, mut fps, mut split) = (false, 90usize, 30f64, "train".to_string());
    while let Some(a) = args.next() {
        let mut val = || {
            args.next()
                .with_context(|| format!("{a} needs a value\n{USAGE}"))
        };
        match a.as_str() {
            "--category" => cat = Some(val()?),
            "--count" => count = val()?.parse().context("--count: not a number")?,
            "--seed" => seed = val()?.parse().context("--seed: not a number")?,
            "--out" => out = Some(PathBuf::from(val()?)),
            "--size" => size = val()?.parse().context("--size: not a number")?,
            "--model" => model = PathBuf::from(val()?),
            "--assets" => assets = PathBuf::from(val()?),
            "--prior" => prior = PathBuf::from(val()?),
            "--threads" => threads = Some(val()?.parse().context("--threads: not a number")?),
            "--video" => video = true,
            "--frames" => frames = val()?.parse().context("--frames: not a number")?,
            "--fps" => fps = val()?.parse().context("--fps: not a number")?,
            "--split" => split = val()?,
            "--motions" => motions = PathBuf::from(val()?),
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(());
            }
            _ => bail!("unknown argument {a:?}\n{USAGE}"),
        }
    }
    let out = out.with_context(|| format!("--out is required\n{USAGE}"))?;
    let workers = threads
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
        .clamp(1, 64);
    if video {
        if cat.is_some() {
            bail!("--video and --category exclude each other\n{USAGE}");
        }
        if size < 16 || frames == 0 || fps.is_nan() || fps <= 0.0 {
            bail!("--size must be at least 16, --frames at least 1 and --fps above 0");
        }
        if split != "train" && split != "test" {
            bail!("--split must be train or test");
        }
        let options = VideoOptions {
            width: size,
            height: size,
            frames,
            fps,
            split,
        };
        return write_videos(
            &model, &assets, &motions, &out, seed, count, &options, workers,
        );
    }
    let cat = cat.with_context(|| format!("--category is required\n{USAGE}"))?;
    let cats: Vec<Category> = if cat == "all" {
        Category::ALL.to_vec()
    } else {
        vec![Category::parse(&cat).with_context(|| format!("unknown category {cat:?}\n{USAGE}"))?]
    };
    if size < 16 {
        bail!("--size must be at least 16");
    }
    let garment_split = troupe_synth::loose::Split::parse(&split)
        .with_context(|| format!("--split must be train or test, not {split:?}"))?;
    let t0 = Instant::now();
    let mut generator = Generator::load(&model, &assets)?;
    generator.set_garment_split(garment_split);
    if cats.contains(&Category::Contact) {
        generator.load_pose_prior(&prior)?;
    }
    let load = t0.elapsed().as_secs_f64();
    let options = SynthOptions {
        width: size,
        height: size,
    };
    let t1 = Instant::now();
    let jobs: Vec<(Category, u64)> = cats
        .iter()
        .flat_map(|&c| (0..count).map(move |i| (c, i)))
        .collect();
    // Scenes are independent and seeded by (seed, category, index): the output does not depend
    // on the number of workers.
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| -> Result<()> {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| -> Result<()> {
                    loop {
                        let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&(c, i)) = jobs.get(j) else {
                            return Ok(());
                        };
                        let scene = generator.generate(c, seed, i, &options)?;
                        write_scene(
                            &generator,
                            &scene,
                            &out.join(format!("{}_{i:05}", c.name())),
                            seed,
                            i,
                        )?;
                    }
                })
            })
            .collect();
        for h in handles {
            h.join()
                .map_err(|_| anyhow::anyhow!("a worker thread panicked"))??;
        }
        Ok(())
    })?;
    let n = jobs.len();
    let dt = t1.elapsed().as_secs_f64();
    println!("wrote {n} scenes to {} in {dt:.2} s ({:.2} scenes/s at {size}x{size}, {workers} worker threads; model and assets loaded in {load:.2} s)", out.display(), n as f64 / dt.max(1e-9));
    Ok(())
}

/// `--video`: plans every sequence, makes their frames on `workers` threads (each frame from its
/// sequence's plan alone, so the files do not depend on the thread count), then writes each
/// sequence's `sequence.json`.
#[allow(clippy::too_many_arguments)]
fn write_videos(
    model: &std::path::Path,
    assets: &std::path::Path,
    motions: &std::path::Path,
    out: &std::path::Path,
    seed: u64,
    count: u64,
    options: &VideoOptions,
    workers: usize,
) -> Result<()> {
    let t0 = Instant::now();
    let generator = Generator::load(model, assets)?;
    let motions = Motions::load(motions, &generator.model)?;
    let plans = (0..count)
        .map(|i| generator.video_plan(&motions, seed, i, options))
        .collect::<Result<Vec<_>, _>>()?;
    let load = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let jobs: Vec<(usize, usize)> = (0..plans.len())
        .flat_map(|s| (0..options.frames).map(move |k| (s, k)))
        .collect();
    let in_view: Vec<Vec<std::sync::Mutex<Vec<usize>>>> = plans
        .iter()
        .map(|_| (0..options.frames).map(|_| Default::default()).collect())
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| -> Result<()> {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| -> Result<()> {
                    loop {
                        let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&(q, k)) = jobs.get(j) else {
                            return Ok(());
                        };
                        let f = generator.video_frame(&motions, &plans[q], k)?;
                        let dir = out
                            .join(format!("video_{q:05}"))
                            .join(format!("frame_{k:05}"));
                        write_scene(&generator, &f.scene, &dir, seed, q as u64)?;
                        *in_view[q][k]
                            .lock()
                            .map_err(|_| anyhow::anyhow!("a worker thread panicked"))? = f.actors;
                    }
                })
            })
            .collect();
        for h in handles {
            h.join()
                .map_err(|_| anyhow::anyhow!("a worker thread panicked"))??;
        }
        Ok(())
    })?;
    for (q, plan) in plans.iter().enumerate() {
        let seen: Vec<Vec<usize>> = in_view[q]
            .iter()
            .map(|m| m.lock().map(|v| v.clone()).unwrap_or_default())
            .collect();
        let actors: Vec<serde_json::Value> = plan
            .actors
            .iter()
            .map(|a| {
                let frames: Vec<usize> = (0..seen.len())
                    .filter(|&k| seen[k].contains(&a.id))
                    .collect();
                let clip = &motions.clips[a.clip];
                serde_json::json!({
                    "id": a.id,
                    "clip": clip.name,
                    "kind": clip.kind,
                    "split": clip.split,
                    "first_frame_in_view": frames.first(),
                    "last_frame_in_view": frames.last(),
                    "frames_in_view": frames.len(),
                })
            })
            .collect();
        let json = serde_json::json!({
            "format": "troupe-synth-sequence",
            "format_version": 1,
            "seed": seed,
            "index": q,
            "fps": options.fps,
            "frames": options.frames,
            "width": options.width,
            "height": options.height,
            "split": options.split,
            "moving_camera": plan.moving_camera,
            "frame_folders": "frame_<k:05>",
            "actors": actors,
            "in_view": seen,
        });
        let path = out.join(format!("video_{q:05}")).join("sequence.json");
        std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
            .with_context(|| format!("{}", path.display()))?;
    }
    let n = jobs.len();
    let dt = t1.elapsed().as_secs_f64();
    println!(
        "wrote {count} sequences ({n} frames) to {} in {dt:.2} s ({:.2} frames/s at {}x{}, {workers} worker threads; model, assets and motions loaded and sequences planned in {load:.2} s)",
        out.display(),
        n as f64 / dt.max(1e-9),
        options.width,
        options.height
    );
    Ok(())
}
