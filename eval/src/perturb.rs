//! `troupe-perturb` (`troupe perturb`): the paper's pose-perturbation experiment. Ground-truth
//! bodies of synthetic scenes are disturbed by Gaussian noise at several levels and refined, with
//! the ground-truth contacts and with the contact stage's; Chamfer distance, P2S and penetration
//! before and after (graph/graphs/perturb.toml, scored by the `troupe eval` machinery).

use std::path::PathBuf;
use std::process::ExitCode;

use troupe_eval::{evaluate, exit_code, load_model, say, EvalError, Evaluation, Summary};

const USAGE: &str =
    "usage: troupe perturb --dataset DIR [--levels 0.05,0.1,0.2] [--out DIR (out/perturb)]
       [--graph graph/graphs/perturb.toml] [--samples N (10000)] [--seed S (1): the noise]
       [--translation-noise M (0)] [--workers N] [--set stage.key=value ...]
       [--model models/body/anny_notoes.safetensors]
For each level (radians: standard deviation of the noise on every axis-angle component of the
global rotation and the body pose) runs the graph over the `troupe synth` scenes of DIR and prints
one table: level x {before, after with the truth's contacts, after with the contact stage's}: CD,
P2S, penetration (all scenes together). Writes perturb.json and perturb.csv into --out, and each
level's eval.json under --out/level_<L>/. Paths are relative to the current folder; the default graph
and the model are the Troupe home's.";

/// The graph's export stages and how the table names them.
const VARIANTS: [(&str, &str); 3] = [
    ("initial", "before"),
    ("refined", "after, truth contacts"),
    ("refined_stage", "after, contact stage"),
];

#[derive(serde::Serialize)]
struct Row {
    level_rad: f64,
    variant: String,
    export: String,
    summary: Summary,
}

/// The evaluation template, the levels, the noise seed and the translation noise.
type Parsed = (Evaluation, Vec<f64>, u64, f64);

fn parse() -> Result<Option<Parsed>, EvalError> {
    let mut it = std::env::args().skip(1);
    let mut dataset = None;
    let mut levels = vec![0.05, 0.1, 0.2];
    let (mut seed, mut translation) = (1u64, 0.0f64);
    let graph = troupe_schemas::home::resolve("graph/graphs/perturb.toml");
    let mut e = Evaluation::new(graph, PathBuf::new(), PathBuf::from("out/perturb"));
    let usage = |m: String| EvalError::Usage(format!("{m}\n{USAGE}"));
    while let Some(arg) = it.next() {
        let mut value = || {
            it.next()
                .ok_or_else(|| usage(format!("{arg} needs a value")))
        };
        let float = |s: &str, name: &str| -> Result<f64, EvalError> {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| usage(format!("{name}: {s:?} is not a number >= 0")))
        };
        match arg.as_str() {
            "--dataset" => dataset = Some(PathBuf::from(value()?)),
            "--levels" => {
                levels = value()?
                    .split(',')
                    .map(|s| float(s, "--levels"))
                    .collect::<Result<_, _>>()?
            }
            "--out" => e.out = PathBuf::from(value()?),
            "--graph" => e.graphs = vec![PathBuf::from(value()?)],
            "--samples" => e.options.samples = float(&value()?, "--samples")?.max(1.0) as usize,
            "--seed" => seed = float(&value()?, "--seed")? as u64,
            "--translation-noise" => translation = float(&value()?, "--translation-noise")?,
            "--workers" => e.workers = float(&value()?, "--workers")?.clamp(1.0, 64.0) as usize,
            "--model" => e.model = PathBuf::from(value()?),
            // more graph overrides, e.g. `--set 'contact.method="learned"'`
            "--set" => e.sets.push(value()?),
            "-h" | "--help" => {
                say(&(USAGE.to_string() + "\n"));
                return Ok(None);
            }
            _ => return Err(usage(format!("unknown argument {arg:?}"))),
        }
    }
    e.dataset = dataset.ok_or_else(|| usage("--dataset is required".into()))?;
    if levels.is_empty() {
        return Err(usage("--levels is empty".into()));
    }
    Ok(Some((e, levels, seed, translation)))
}

fn cell(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.3}"))
}

fn run() -> Result<(), EvalError> {
    let Some((base, levels, seed, translation)) = parse()? else {
        return Ok(());
    };
    let model = load_model(&base.model)?;
    let mut rows = Vec::new();
    for &level in &levels {
        let mut e = base.clone();
        e.out = base.out.join(format!("level_{level}"));
        e.sets = vec![
            format!("oracle.pose_noise_rad={level}"),
            format!("oracle.translation_noise_m={translation}"),
            format!("oracle.seed={seed}"),
        ];
        e.sets.extend(base.sets.iter().cloned());
        let (report, run_s, score_s) = evaluate(&e, &model)?;
        if !report.has_truth {
            return Err(EvalError::Dataset {
                path: base.dataset.clone(),
                why: "the experiment needs `troupe synth` scenes (ground truth)".into(),
            });
        }
        eprintln!(
            "troupe perturb: level {level} rad: graph run {run_s:.1} s, scoring {score_s:.1} s"
        );
        for r in report.graphs.iter().flat_map(|g| &g.exports) {
            let variant = VARIANTS
                .iter()
                .find(|v| v.0 == r.export)
                .map_or(r.export.clone(), |v| v.1.to_string());
            if let Some(all) = r.summaries.last() {
                rows.push(Row {
                    level_rad: level,
                    variant,
                    export: r.export.clone(),
                    summary: all.clone(),
                });
            }
        }
    }
    let head = [
        "level rad",
        "variant",
        "people",
        "CD cm",
        "P2S cm",
        "CD@root cm",
        "pen %",
        "pen mean cm",
        "pen max cm",
        "root err cm",
        "sig IoU",
    ];
    let cells: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let s = &r.summary;
            vec![
                format!("{}", r.level_rad),
                r.variant.clone(),
                format!("{}/{}", s.matched, s.truth_people),
                cell(s.chamfer_cm),
                cell(s.p2s_cm),
                cell(s.chamfer_root_aligned_cm),
                cell(s.penetration_pct),
                cell(s.penetration_mean_cm),
                cell(s.penetration_max_cm),
                cell(s.root_error_cm),
                cell(
                    s.contacts_geometric
                        .and_then(|c| c.signature)
                        .map(|x| x.iou),
                ),
            ]
        })
        .collect();
    let widths: Vec<usize> = (0..head.len())
        .map(|i| {
            cells
                .iter()
                .map(|c| c[i].len())
                .chain([head[i].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |c: Vec<String>| {
        c.iter()
            .enumerate()
            .map(|(i, x)| {
                if i < 2 {
                    format!("{x:<w$}", w = widths[i])
                } else {
                    format!("{x:>w$}", w = widths[i])
                }
            })
            .collect::<Vec<_>>()
            .join("  ")
    };
    say(&(format!(
        "pose perturbation on {} (all scenes; sig IoU: geometric contacts of the bodies):",
        base.dataset.display()
    ) + "\n"));
    say(&(line(head.iter().map(|s| s.to_string()).collect()) + "\n"));
    say(&(line(widths.iter().map(|w| "-".repeat(*w)).collect()) + "\n"));
    for c in &cells {
        say(&(line(c.clone()) + "\n"));
    }
    let io = |p: PathBuf| {
        move |x: String| EvalError::File {
            path: p.clone(),
            why: x,
        }
    };
    std::fs::create_dir_all(&base.out).map_err(|x| io(base.out.clone())(x.to_string()))?;
    let json_path = base.out.join("perturb.json");
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "format": "troupe-perturb/1",
        "dataset": base.dataset.to_string_lossy(),
        "graph": base.graphs[0].to_string_lossy(),
        "samples": base.options.samples,
        "seed": seed,
        "translation_noise_m": translation,
        "rows": rows,
    }))
    .map_err(|x| io(json_path.clone())(x.to_string()))?;
    std::fs::write(&json_path, json + "\n").map_err(|x| io(json_path.clone())(x.to_string()))?;
    let csv_path = base.out.join("perturb.csv");
    let mut csv = head.join(",") + "\n";
    for c in &cells {
        csv += &(c.join(",") + "\n");
    }
    std::fs::write(&csv_path, csv).map_err(|x| io(csv_path.clone())(x.to_string()))?;
    say(&(format!("wrote {} and {}", json_path.display(), csv_path.display()) + "\n"));
    Ok(())
}

fn main() -> ExitCode {
    // a stop request stops the graph run cleanly and ends with an error, nothing half-written
    troupe_graph::signal::catch_stop_signals();
    exit_code("troupe perturb", run())
}
