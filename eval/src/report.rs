//! What evaluation reports: the printed tables ([`tables`]), one per graph and export stage with a
//! row per category and, for several, one side by side; the files `eval.json` and `eval.csv` and
//! the comparison picture ([`write_outputs`], `plot`).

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
    c.extend(["pen %", "pen >5mm %", "pen mean cm", "pen max cm"]);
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
    r.push(cell(s.penetration_deep_pct, 2));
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
    /// Per video sequence, then `all` (empty without sequences; `crate::sequence`).
    pub sequences: Vec<crate::sequence::SequenceScores>,
    pub scenes: Vec<SceneScores>,
}

impl ExportResults {
    fn predicted_contacts(&self) -> bool {
        self.scenes.iter().any(|s| s.contacts_predicted.is_some())
    }
}

/// Lays out `rows` under `head` in columns (the first left-aligned, the others right-aligned), with
/// a rule under the header; `groups` (name, columns spanned), when given, is a line above.
fn layout(head: &[String], rows: &[Vec<String>], groups: Option<&[(String, usize)]>) -> String {
    let mut widths: Vec<usize> = (0..head.len())
        .map(|i| {
            rows.iter()
                .map(|r| r[i].len())
                .chain([head[i].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    if let Some(groups) = groups {
        // widen a group's last column when its name is longer than its columns
        let mut first = 1;
        for (name, span) in groups {
            let cols = first..first + span;
            let have = widths[cols.clone()].iter().sum::<usize>() + 2 * (span - 1);
            if name.len() > have {
                widths[cols.end - 1] += name.len() - have;
            }
            first += span;
        }
        let mut line = " ".repeat(widths[0]);
        let mut first = 1;
        for (name, span) in groups {
            let w = widths[first..first + span].iter().sum::<usize>() + 2 * (span - 1);
            line += &format!("  {name:<w$}");
            first += span;
        }
        out += line.trim_end();
        out += "\n";
    }
    let line = |cells: &[String]| -> String {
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
    out += &line(head);
    out += &line(&widths.iter().map(|w| "-".repeat(*w)).collect::<Vec<_>>());
    for r in rows {
        out += &line(r);
    }
    out
}

/// The figures of the side-by-side table, per graph and export: header and cell of a row.
fn compare_columns(has_truth: bool) -> Vec<&'static str> {
    if has_truth {
        vec![
            "found",
            "CD cm",
            "CD@root cm",
            "root err cm",
            "pen %",
            "sig IoU",
        ]
    } else {
        vec!["found", "pen %"]
    }
}

fn compare_cells(s: Option<&Summary>, has_truth: bool) -> Vec<String> {
    let n = compare_columns(has_truth).len();
    let Some(s) = s else {
        return vec!["-".into(); n];
    };
    let c = |v: Option<f64>, d: usize| cell(v, d, false);
    if has_truth {
        vec![
            format!("{}/{}", s.matched, s.truth_people),
            c(s.chamfer_cm, 2),
            c(s.chamfer_root_aligned_cm, 2),
            c(s.root_error_cm, 1),
            c(s.penetration_pct, 2),
            s.contacts_geometric
                .and_then(|x| x.signature)
                .map_or("-".into(), |x| format!("{:.3}", x.iou)),
        ]
    } else {
        vec![s.predicted_people.to_string(), c(s.penetration_pct, 2)]
    }
}

/// The printed tables: one per graph and export stage, a row per category; with more than one
/// graph or export, then a side-by-side table of the main figures (a column group per graph and
/// export; a category that one of them lacks shows `-`).
pub fn tables(report: &Report) -> String {
    let has_truth = report.has_truth;
    let several_graphs = report.graphs.len() > 1;
    let mut out = String::new();
    for g in &report.graphs {
        for r in &g.exports {
            let pc = r.predicted_contacts();
            let head: Vec<String> = columns(has_truth, pc)
                .iter()
                .map(|s| s.to_string())
                .collect();
            let rows: Vec<Vec<String>> = r
                .summaries
                .iter()
                .map(|s| row(s, has_truth, pc, false))
                .collect();
            if several_graphs {
                out += &format!("graph `{}`, export `{}`:\n", g.label, r.export);
            } else {
                out += &format!("export `{}`:\n", r.export);
            }
            out += &layout(&head, &rows, None);
            out += "\n";
            if !r.sequences.is_empty() {
                out += "sequences:\n";
                let head: Vec<String> = SEQUENCE_COLUMNS.iter().map(|s| s.to_string()).collect();
                let rows: Vec<Vec<String>> =
                    r.sequences.iter().map(|s| sequence_row(s, false)).collect();
                out += &layout(&head, &rows, None);
                out += "\n";
            }
        }
    }
    let groups = report.groups();
    if groups.len() > 1 {
        let categories = report.categories();
        let per = compare_columns(has_truth);
        let mut head = vec!["category".to_string()];
        for _ in &groups {
            head.extend(per.iter().map(|s| s.to_string()));
        }
        let rows: Vec<Vec<String>> = categories
            .iter()
            .map(|c| {
                let mut r = vec![c.to_string()];
                for (_, e) in &groups {
                    let s = e.summaries.iter().find(|s| &s.category == c);
                    r.extend(compare_cells(s, has_truth));
                }
                r
            })
            .collect();
        let names: Vec<(String, usize)> = groups
            .iter()
            .map(|(name, _)| (name.clone(), per.len()))
            .collect();
        out += "side by side (graph / export):\n";
        out += &layout(&head, &rows, Some(&names));
        out += "\n";
    }
    out
}

/// The columns of the sequence table and `sequences.csv`.
const SEQUENCE_COLUMNS: [&str; 9] = [
    "sequence",
    "frames",
    "actors",
    "found",
    "ID switches",
    "fragmentations",
    "motion err cm",
    "accel err cm/f2",
    "root err cm",
];

fn sequence_row(s: &crate::sequence::SequenceScores, csv: bool) -> Vec<String> {
    vec![
        s.name.clone(),
        s.frames.to_string(),
        s.actors.to_string(),
        format!("{}/{}", s.matched_observations, s.truth_observations),
        s.id_switches.to_string(),
        s.fragmentations.to_string(),
        cell(s.motion_error_cm, 2, csv),
        cell(s.acceleration_error_cm, 2, csv),
        cell(s.root_error_cm, 1, csv),
    ]
}

/// The format `eval.json` names (2: the figures grouped per graph, for side-by-side evaluation;
/// 3: `sequences` per export and the matched people's two roots, for video sequences).
pub const REPORT_FORMAT: &str = "troupe-eval/3";

/// The results of one graph.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GraphResults {
    /// How the tables and files name it (`crate::graph_labels`).
    pub label: String,
    /// The graph file, as given.
    pub graph: String,
    /// The run's folder (exports, `run.log`).
    pub run: String,
    pub exports: Vec<ExportResults>,
}

/// Everything `eval.json` holds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub format: &'static str,
    pub dataset: String,
    pub samples: usize,
    /// `"clothed"`: every export scored against the clothed truth; `"by_kind"`: bodies against
    /// the body truth, clothed meshes against the clothed truth.
    pub truth: &'static str,
    pub has_truth: bool,
    pub graphs: Vec<GraphResults>,
}

impl Report {
    /// Every (graph, export) pair in order, named `export` for one graph and `graph / export`
    /// for several.
    pub fn groups(&self) -> Vec<(String, &ExportResults)> {
        let several = self.graphs.len() > 1;
        self.graphs
            .iter()
            .flat_map(|g| {
                g.exports.iter().map(move |r| {
                    let name = if several {
                        format!("{} / {}", g.label, r.export)
                    } else {
                        r.export.clone()
                    };
                    (name, r)
                })
            })
            .collect()
    }

    /// The categories of every group, in the order first met, `all` last (as in every table).
    pub fn categories(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for (_, r) in self.groups() {
            for s in &r.summaries {
                if !out.contains(&s.category) {
                    out.push(s.category.clone());
                }
            }
        }
        if let Some(i) = out.iter().position(|c| c == "all") {
            let all = out.remove(i);
            out.push(all);
        }
        out
    }
}

/// Writes `eval.json` (everything, per scene too), `eval.csv` (the table rows, one per graph,
/// export stage and category) and, with ground truth, the comparison picture (`compare.svg`,
/// `compare.png`: `plot`) into `out`.
pub fn write_outputs(out: &Path, report: &Report) -> Result<(), EvalError> {
    std::fs::create_dir_all(out).map_err(|e| file_error(out)(e.to_string()))?;
    let json = serde_json::to_string_pretty(report).map_err(|e| file_error(out)(e.to_string()))?;
    let path = out.join("eval.json");
    troupe_geometry::io::write_bytes_atomically(&path, (json + "\n").as_bytes())
        .map_err(|e| file_error(&path)(e.to_string()))?;
    let pc = report
        .graphs
        .iter()
        .flat_map(|g| &g.exports)
        .any(|r| r.predicted_contacts());
    let mut csv = String::from("graph,export,");
    csv += &columns(report.has_truth, pc).join(",");
    csv += "\n";
    for g in &report.graphs {
        for r in &g.exports {
            for s in &r.summaries {
                csv += &format!(
                    "{},{},{}\n",
                    g.label,
                    r.export,
                    row(s, report.has_truth, pc, true).join(",")
                );
            }
        }
    }
    let path = out.join("eval.csv");
    troupe_geometry::io::write_bytes_atomically(&path, csv.as_bytes())
        .map_err(|e| file_error(&path)(e.to_string()))?;
    // Video sequences: their rows in `sequences.csv` (eval.csv keeps its per-category layout;
    // the frames are in it as category `video`).
    if report
        .graphs
        .iter()
        .flat_map(|g| &g.exports)
        .any(|r| !r.sequences.is_empty())
    {
        let mut csv = String::from("graph,export,");
        csv += &SEQUENCE_COLUMNS.join(",");
        csv += ",found_observations,truth_observations,motion_pairs,acceleration_triples\n";
        for g in &report.graphs {
            for r in &g.exports {
                for s in &r.sequences {
                    let mut cells = sequence_row(s, true);
                    cells[3] = s.matched_observations.to_string();
                    csv += &format!(
                        "{},{},{},{},{},{},{}\n",
                        g.label,
                        r.export,
                        cells.join(","),
                        s.matched_observations,
                        s.truth_observations,
                        s.motion_pairs,
                        s.acceleration_triples
                    );
                }
            }
        }
        let path = out.join("sequences.csv");
        troupe_geometry::io::write_bytes_atomically(&path, csv.as_bytes())
            .map_err(|e| file_error(&path)(e.to_string()))?;
    }
    if report.has_truth {
        crate::plot::write_comparison(out, report)?;
    }
    Ok(())
}
