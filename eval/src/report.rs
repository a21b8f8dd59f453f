//! What evaluation reports: the printed tables ([`tables`]), one per export stage with a row per
//! category, and the files `eval.json` and `eval.csv` ([`write_outputs`]).

use std::path::Path;

use crate::error::file_error;
use crate::{ContactSummary, EvalError, SceneScores, Summary};

fn cell(v: Option<f64>, decimals: usize, csv: bool) -> String {
    // The CSV keeps more digits than the printed table.
    let decimals = if csv { decimals.max(6) } else { decimals };
    v.map_or(if csv { String::new() } else { "-".into() }, |x| {
        format!("{x:.decimals$}")
    })
}

/// The columns of a table and the CSV, with their headers.
fn columns(has_truth: bool, predicted_contacts: bool) -> Vec<&'static str> {
    let mut c = vec!["category", "scenes", "people", "found", "missed", "extra"];
    if has_truth {
        c.extend(["CD cm", "P2S cm", "CD@root cm", "P2S@root cm"]);
    }
    c.extend(["pen %", "pen mean cm", "pen max cm"]);
    if has_truth {
        c.extend([
            "GT pen %",
            "sig IoU",
            "seg IoU",
            "false contacts",
            "contact F1",
        ]);
        if predicted_contacts {
            c.extend([
                "pred sig IoU",
                "pred seg IoU",
                "pred false contacts",
                "pred contact F1",
                "pred sig IoU both found",
                "pred seg IoU both found",
            ]);
        }
        c.extend([
            "root err cm",
            "depth order %",
            "MPJPE cm",
            "PA-MPJPE cm",
            "pair dist err %",
        ]);
    }
    c
}

fn row(s: &Summary, has_truth: bool, predicted_contacts: bool, csv: bool) -> Vec<String> {
    let cell = |v: Option<f64>, d: usize| cell(v, d, csv);
    let mut r = vec![
        s.category.clone(),
        s.scenes.to_string(),
        if has_truth {
            s.truth_people.to_string()
        } else {
            "-".into()
        },
        if has_truth {
            s.matched.to_string()
        } else {
            s.predicted_people.to_string()
        },
        if has_truth {
            s.missed.to_string()
        } else {
            "-".into()
        },
        if has_truth {
            s.extra.to_string()
        } else {
            "-".into()
        },
    ];
    if has_truth {
        r.push(cell(s.chamfer_cm, 3));
        r.push(cell(s.p2s_cm, 3));
        r.push(cell(s.chamfer_root_aligned_cm, 3));
        r.push(cell(s.p2s_root_aligned_cm, 3));
    }
    r.push(cell(s.penetration_pct, 2));
    r.push(cell(s.penetration_mean_cm, 2));
    r.push(cell(s.penetration_max_cm, 2));
    if has_truth {
        r.push(cell(s.truth_penetration_pct, 2));
        let iou = |x: Option<crate::Scores>| x.map_or("-".into(), |x| format!("{:.3}", x.iou));
        let contact = |c: &Option<ContactSummary>| -> [String; 4] {
            match c {
                Some(c) => [
                    iou(c.signature),
                    iou(c.segmentation),
                    format!("{}/{}", c.false_contacts, c.pairs_without_contact),
                    cell(c.contact_f1, 3),
                ],
                None => ["-".into(), "-".into(), "-".into(), "-".into()],
            }
        };
        r.extend(contact(&s.contacts_geometric));
        if predicted_contacts {
            r.extend(contact(&s.contacts_predicted));
            let c = s.contacts_predicted.as_ref();
            r.push(iou(c.and_then(|c| c.signature_found)));
            r.push(iou(c.and_then(|c| c.segmentation_found)));
        }
        r.push(cell(s.root_error_cm, 2));
        r.push(cell(s.depth_order_pct, 1));
        r.push(cell(s.mpjpe_cm, 2));
        r.push(cell(s.pa_mpjpe_cm, 2));
        r.push(cell(s.pair_distance_error_pct, 1));
    }
    r
}

/// The results of one export stage.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportResults {
    /// The export stage's id.
    pub export: String,
    pub summaries: Vec<Summary>,
    pub scenes: Vec<SceneScores>,
}

impl ExportResults {
    fn predicted_contacts(&self) -> bool {
        self.scenes.iter().any(|s| s.contacts_predicted.is_some())
    }
}

/// The printed tables: one per export stage, a row per category.
pub fn tables(results: &[ExportResults], has_truth: bool) -> String {
    let mut out = String::new();
    for r in results {
        let pc = r.predicted_contacts();
        let head = columns(has_truth, pc);
        let rows: Vec<Vec<String>> = r
            .summaries
            .iter()
            .map(|s| row(s, has_truth, pc, false))
            .collect();
        let widths: Vec<usize> = (0..head.len())
            .map(|i| {
                rows.iter()
                    .map(|r| r[i].len())
                    .chain([head[i].len()])
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        out += &format!("export `{}`:\n", r.export);
        let line = |cells: Vec<String>| -> String {
            cells
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    if i == 0 {
                        format!("{c:<w$}", w = widths[i])
                    } else {
                        format!("{c:>w$}", w = widths[i])
                    }
                })
                .collect::<Vec<_>>()
                .join("  ")
                + "\n"
        };
        out += &line(head.iter().map(|s| s.to_string()).collect());
        out += &line(widths.iter().map(|w| "-".repeat(*w)).collect());
        for r in rows {
            out += &line(r);
        }
        out += "\n";
    }
    out
}

/// Everything `eval.json` holds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub format: &'static str,
    pub graph: String,
    pub dataset: String,
    pub samples: usize,
    pub has_truth: bool,
    pub exports: Vec<ExportResults>,
}

/// Writes `eval.json` (everything, per scene too) and `eval.csv` (the table rows, one per export
/// stage and category) into `out`.
pub fn write_outputs(out: &Path, report: &Report) -> Result<(), EvalError> {
    std::fs::create_dir_all(out).map_err(|e| file_error(out)(e.to_string()))?;
    let json = serde_json::to_string_pretty(report).map_err(|e| file_error(out)(e.to_string()))?;
    let path = out.join("eval.json");
    troupe_geometry::io::write_bytes_atomically(&path, (json + "\n").as_bytes())
        .map_err(|e| file_error(&path)(e.to_string()))?;
    let pc = report.exports.iter().any(|r| r.predicted_contacts());
    let mut csv = String::from("export,");
    csv += &columns(report.has_truth, pc).join(",");
    csv += "\n";
    for r in &report.exports {
        for s in &r.summaries {
            csv += &format!(
                "{},{}\n",
                r.export,
                row(s, report.has_truth, pc, true).join(",")
            );
        }
    }
    let path = out.join("eval.csv");
    troupe_geometry::io::write_bytes_atomically(&path, csv.as_bytes())
        .map_err(|e| file_error(&path)(e.to_string()))?;
    Ok(())
}
