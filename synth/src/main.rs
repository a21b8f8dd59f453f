//! `troupe-synth` (`troupe synth`): writes synthetic scenes with ground truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, SynthOptions};

const USAGE: &str = "usage: troupe-synth --category single|occluded|interacting|close|three|all|contact --count N --seed S --out DIR
       [--size PIXELS (512)] [--model models/body/anny_notoes.safetensors] [--assets assets/makehuman]
       [--prior models/prior/pose_gmm.safetensors (the poses of the contact category)]
       [--threads N (all cores): scenes generated at once; the output does not depend on it]
Writes DIR/<category>_<index>/ per scene (layout: docs/synth.md) and prints scenes per second.
`all` is the paper's five categories; `contact` (procedural contacts and hard negatives) is asked for by name.";

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let (mut cat, mut count, mut seed, mut out, mut size) = (None, 10u64, 0u64, None, 512u32);
    // the installation's files by default (troupe_schemas::home), the user's relative to here
    let mut model = troupe_schemas::home::resolve("models/body/anny_notoes.safetensors");
    let mut assets = troupe_schemas::home::resolve("assets/makehuman");
    let mut prior = troupe_schemas::home::resolve("models/prior/pose_gmm.safetensors");
    let mut threads: Option<usize> = None;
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
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(());
            }
            _ => bail!("unknown argument {a:?}\n{USAGE}"),
        }
    }
    let cat = cat.with_context(|| format!("--category is required\n{USAGE}"))?;
    let out = out.with_context(|| format!("--out is required\n{USAGE}"))?;
    let cats: Vec<Category> = if cat == "all" {
        Category::ALL.to_vec()
    } else {
        vec![Category::parse(&cat).with_context(|| format!("unknown category {cat:?}\n{USAGE}"))?]
    };
    if size < 16 {
        bail!("--size must be at least 16");
    }
    let t0 = Instant::now();
    let mut generator = Generator::load(&model, &assets)?;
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
    let workers = threads
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
        .clamp(1, 64);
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
