//! Scenes per second at 512 x 512: per category on one worker (generation alone, then with the
//! files written), and all categories on all cores. `cargo bench -p troupe-synth --bench synth`.

use std::path::Path;
use std::time::Instant;

use troupe_synth::output::write_scene;
use troupe_synth::scene::{Category, Generator, SynthOptions};

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let g = Generator::load(
        &root.join("models/body/anny_notoes.safetensors"),
        &root.join("assets/makehuman"),
    )
    .expect("load");
    let options = SynthOptions {
        width: 512,
        height: 512,
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let n = 10u64;
    println!("troupe-synth, 512x512, {n} scenes per category");
    for c in Category::ALL {
        let t = Instant::now();
        for i in 0..n {
            std::hint::black_box(g.generate(c, 1, i, &options).expect("generate"));
        }
        let gen = n as f64 / t.elapsed().as_secs_f64();
        let t = Instant::now();
        for i in 0..n {
            let s = g.generate(c, 1, i, &options).expect("generate");
            write_scene(&g, &s, &tmp.path().join(format!("{}_{i}", c.name())), 1, i)
                .expect("write");
        }
        let all = n as f64 / t.elapsed().as_secs_f64();
        println!("  {:<12} 1 worker: {gen:6.2} scenes/s generated, {all:6.2} scenes/s generated and written", c.name());
    }
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let jobs: Vec<(Category, u64)> = Category::ALL
        .iter()
        .flat_map(|&c| (0..n).map(move |i| (c, i)))
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let t = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(&(c, i)) = jobs.get(j) else { return };
                let scene = g.generate(c, 2, i, &options).expect("generate");
                write_scene(
                    &g,
                    &scene,
                    &tmp.path().join(format!("all_{}_{i}", c.name())),
                    2,
                    i,
                )
                .expect("write");
            });
        }
    });
    let rate = jobs.len() as f64 / t.elapsed().as_secs_f64();
    println!("  all categories, {workers} workers: {rate:.2} scenes/s generated and written (goal: 10 on 2 cores)");
}
