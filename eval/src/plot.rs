//! The comparison picture of an evaluation (`compare.svg`, `compare.png`): per category, a bar per
//! graph and export for each of four figures (CD@root, root error, the meshes' contact signature
//! IoU, penetration), so that graphs evaluated side by side can be compared at a glance.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::file_error;
use crate::{EvalError, Report, Summary};

const WIDTH: u32 = 1400;
const HEIGHT: u32 = 900;
/// The font every text of the picture uses, embedded (DejaVu Sans, from the `dejavu` crate), so
/// that the picture is the same on a machine without system fonts.
const FONT: &str = "sans-serif";

/// One panel: its title, how a category's row gives its value, and the least top of its axis (so
/// that near-zero figures, such as the truth fed back, do not fill the panel).
struct Figure {
    title: &'static str,
    value: fn(&Summary) -> Option<f64>,
    least_top: f64,
}

const FIGURES: [Figure; 4] = [
    Figure {
        title: "CD@root (cm, lower is better)",
        value: |s| s.chamfer_root_aligned_cm,
        least_top: 1.0,
    },
    Figure {
        title: "root error (cm, lower is better)",
        value: |s| s.root_error_cm,
        least_top: 1.0,
    },
    Figure {
        title: "contact signature IoU of the meshes (higher is better)",
        value: |s| {
            s.contacts_geometric
                .and_then(|c| c.signature)
                .map(|x| x.iou)
        },
        least_top: 1.0,
    },
    Figure {
        title: "penetration (% of vertices, lower is better)",
        value: |s| s.penetration_pct,
        least_top: 0.1,
    },
];

/// A colour per group, distinct for the first ten (Tableau 10), then repeating.
const COLOURS: [(u8, u8, u8); 10] = [
    (78, 121, 167),
    (242, 142, 43),
    (225, 87, 89),
    (118, 183, 178),
    (89, 161, 79),
    (237, 201, 72),
    (176, 122, 161),
    (255, 157, 167),
    (156, 117, 95),
    (186, 176, 172),
];

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // the embedded font is a valid TrueType file; a failure would only drop the text
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, report: &Report) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let groups = report.groups();
    let cats = report.categories();
    let n = cats.len().max(1) as f64;
    // the legend under the title, in rows of as many names as fit (about 8 px per character)
    let mut rows: Vec<Vec<usize>> = vec![Vec::new()];
    let mut used = 0;
    for (g, (name, _)) in groups.iter().enumerate() {
        let w = 40 + 8 * name.chars().count() as u32;
        if used + w > WIDTH - 40 && !rows[rows.len() - 1].is_empty() {
            rows.push(Vec::new());
            used = 0;
        }
        used += w;
        if let Some(last) = rows.last_mut() {
            last.push(g);
        }
    }
    let (title, rest) = root.split_vertically(40 + 24 * rows.len() as u32);
    title
        .draw(&Text::new(
            format!("troupe eval: {}", report.dataset),
            (WIDTH as i32 / 2, 8),
            (FONT, 22)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Top)),
        ))
        .map_err(e)?;
    for (r, row) in rows.iter().enumerate() {
        let y = 44 + 24 * r as i32;
        let mut x = 20;
        for &g in row {
            let (cr, cg, cb) = COLOURS[g % COLOURS.len()];
            title
                .draw(&Rectangle::new(
                    [(x, y), (x + 16, y + 16)],
                    RGBColor(cr, cg, cb).filled(),
                ))
                .map_err(e)?;
            let name = &groups[g].0;
            title
                .draw(&Text::new(
                    name.clone(),
                    (x + 22, y + 8),
                    (FONT, 15)
                        .into_font()
                        .color(&BLACK)
                        .pos(Pos::new(HPos::Left, VPos::Center)),
                ))
                .map_err(e)?;
            x += 40 + 8 * name.chars().count() as i32;
        }
    }
    let bar = 0.8 / groups.len().max(1) as f64;
    // values written on the bars only while they fit
    let label_values = groups.len() <= 3;
    for (panel, figure) in rest.split_evenly((2, 2)).iter().zip(&FIGURES) {
        let values: Vec<Vec<Option<f64>>> = groups
            .iter()
            .map(|(_, r)| {
                cats.iter()
                    .map(|c| {
                        r.summaries
                            .iter()
                            .find(|s| &s.category == c)
                            .and_then(figure.value)
                            .filter(|v| v.is_finite())
                    })
                    .collect()
            })
            .collect();
        let top = values
            .iter()
            .flatten()
            .flatten()
            .fold(0.0f64, |m, v| m.max(*v));
        let top = (top * 1.15).max(figure.least_top);
        let mut chart = ChartBuilder::on(panel)
            .caption(figure.title, (FONT, 18))
            .margin(12)
            .x_label_area_size(34)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.5..n - 0.5, 0.0..top)
            .map_err(e)?;
        let names = cats.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .max_light_lines(1)
            .x_labels(cats.len().max(1))
            .x_label_formatter(&move |x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 {
                    names.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .label_style((FONT, 14))
            .draw()
            .map_err(e)?;
        for (g, vals) in values.iter().enumerate() {
            let (r, gr, b) = COLOURS[g % COLOURS.len()];
            let colour = RGBColor(r, gr, b);
            let left = -0.4 + g as f64 * bar;
            chart
                .draw_series(vals.iter().enumerate().filter_map(|(i, v)| {
                    v.map(|v| {
                        let x0 = i as f64 + left;
                        Rectangle::new([(x0, 0.0), (x0 + bar * 0.92, v)], colour.filled())
                    })
                }))
                .map_err(e)?;
            // a figure that a category lacks (no pair in contact, one person) is marked, not 0
            chart
                .draw_series(vals.iter().enumerate().filter_map(|(i, v)| {
                    let x = i as f64 + left + bar * 0.46;
                    let (text, y) = match v {
                        None if label_values => ("n/a".to_string(), 0.0),
                        None => ("-".to_string(), 0.0),
                        Some(v) if label_values => (format!("{v:.2}"), *v),
                        Some(_) => return None,
                    };
                    Some(Text::new(
                        text,
                        (x, y),
                        (FONT, 12)
                            .into_font()
                            .color(&BLACK)
                            .pos(Pos::new(HPos::Center, VPos::Bottom)),
                    ))
                }))
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Writes `compare.svg` and `compare.png` of `report` into `out` (each written whole or not at
/// all).
pub fn write_comparison(out: &Path, report: &Report) -> Result<(), EvalError> {
    register_font();
    let svg_path = out.join("compare.svg");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, report).map_err(file_error(&svg_path))?;
    }
    troupe_geometry::io::write_bytes_atomically(&svg_path, svg.as_bytes())
        .map_err(|x| file_error(&svg_path)(x.to_string()))?;

    let png_path = out.join("compare.png");
    let mut rgb = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, report).map_err(file_error(&png_path))?;
    }
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        WIDTH,
        HEIGHT,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|x| file_error(&png_path)(x.to_string()))?;
    troupe_geometry::io::write_bytes_atomically(&png_path, &png)
        .map_err(|x| file_error(&png_path)(x.to_string()))?;
    Ok(())
}
