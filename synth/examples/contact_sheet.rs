//! Contact sheet of generated scenes: `cargo run --release -p troupe-synth --example
//! contact_sheet -- DIR OUT.png [TILE] [COLUMNS]` tiles every `DIR/*/rgb.png` (sorted by name).

use image::{imageops, RgbImage};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() >= 3,
        "usage: contact_sheet DIR OUT.png [TILE 256] [COLUMNS 5]"
    );
    let tile: u32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(256);
    let cols: u32 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let mut dirs: Vec<_> = std::fs::read_dir(&args[1])?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("rgb.png").exists())
        .collect();
    dirs.sort();
    let rows = (dirs.len() as u32).div_ceil(cols);
    let mut sheet = RgbImage::new(cols * tile, rows * tile);
    for (i, d) in dirs.iter().enumerate() {
        let img = image::open(d.join("rgb.png"))?.into_rgb8();
        let small = imageops::resize(&img, tile, tile, imageops::FilterType::Triangle);
        imageops::replace(
            &mut sheet,
            &small,
            ((i as u32 % cols) * tile) as i64,
            ((i as u32 / cols) * tile) as i64,
        );
    }
    sheet.save(&args[2])?;
    Ok(())
}
