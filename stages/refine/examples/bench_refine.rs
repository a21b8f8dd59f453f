//! Benchmark and perturbation experiment: refinement of two 12,272-vertex people of synthetic close
//! scenes, disturbed into each other (truth signature). Run in release from anywhere:
//!
//! ```text
//! cargo run --release -p troupe-refine --example bench_refine -- [--scenes N] [--seed S]
//!     [--towards M] [--noise RAD] [--set key=value ...]
//! ```
//! Phase 1 runs on the config's `translation_body_model` (none by default: on the 12k body;
//! `--set translation_body_model=models/body/anny_notoes_collapse10pc.safetensors`: on the
//! 1,229-vertex body).
//! `--set` takes the refine stage's config keys (`weights.contact=50`, `joint.iterations=10`, ...).
//! Prints per scene: penetration share (> 5 mm) before -> after, the worst truth region-pair gap,
//! L_opt and each term before -> after, iterations, and the time per phase, iteration and term.

#[path = "../tests/common/mod.rs"]
mod common;

use troupe_body::BodyModel;
use troupe_refine::{refine_group_with, RefineConfig, Topology};
use troupe_synth::scene::Category;

/// CPU time of the whole process so far (all threads, user + system), milliseconds, from
/// `/proc/self/stat` (clock ticks, usually 10 ms); None where that cannot be read. Unlike the
/// wall-clock times, it barely depends on how busy the machine is.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command's closing parenthesis; utime and stime are the 14th and 15th.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // sysconf(_SC_CLK_TCK) is 100 on Linux.
    Some(ticks * 10.0)
}

fn main() -> anyhow::Result<()> {
    let mut scenes = 6u64;
    let mut seed = 7u64;
    let mut towards = 0.06;
    let mut noise = 0.05;
    let mut config = serde_json::to_value(RefineConfig::default())?;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{a} needs a value"))
        };
        match a.as_str() {
            "--scenes" => scenes = value()?.parse()?,
            "--seed" => seed = value()?.parse()?,
            "--towards" => towards = value()?.parse()?,
            "--noise" => noise = value()?.parse()?,
            "--mean-contact" => config["contact_mean"] = serde_json::Value::Bool(true),
            "--set" => {
                let kv = value()?;
                let (k, v) = kv
                    .split_once('=')
                    .ok_or_else(|| anyhow::anyhow!("--set {kv}: expected key=value"))?;
                let mut node = &mut config;
                for part in k.split('.') {
                    node = node
                        .get_mut(part)
                        .ok_or_else(|| anyhow::anyhow!("--set {k}: no such config key"))?;
                }
                *node = serde_json::from_str(v).unwrap_or(serde_json::Value::String(v.into()));
            }
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    let config: RefineConfig = serde_json::from_value(config)?;
    let model = BodyModel::load(common::notoes_path())?;
    let topology = Topology::new(&model);
    let coarse = match &config.translation_body_model {
        Some(path) => {
            let m = BodyModel::load(common::repo_root().join(path))?;
            let t = Topology::new(&m);
            Some((m, t))
        }
        None => None,
    };
    let generator = common::generator();
    let dir = tempfile::tempdir()?;
    println!(
        "refine bench: {scenes} close scenes (seed {seed}), disturbed {:.0} cm towards each other, pose noise {noise} rad",
        towards * 100.0
    );
    let mut totals = Vec::new();
    let mut passed = 0usize;
    let mut cds: Vec<(f64, f64, f64, f64)> = Vec::new();
    let mut pair_shares: Vec<(f64, f64)> = Vec::new();
    let mut met_flags: Vec<bool> = Vec::new();
    for index in 0..scenes {
        let truth = common::scene(&generator, Category::Close, seed, index, dir.path());
        let initial = common::disturbed(&truth, towards, noise, index + 1);
        let objective_on = |m, t| {
            common::objective(
                m,
                t,
                initial.clone(),
                vec![common::truth_signature(&truth, 0, 1)],
                &config,
            )
        };
        let objective = objective_on(&model, &topology);
        let coarse_objective = coarse.as_ref().map(|(m, t)| objective_on(m, t));
        let cpu_start = process_cpu_ms();
        let r = refine_group_with(&objective, coarse_objective.as_ref(), &config.solve)?;
        let cpu_ms = process_cpu_ms().zip(cpu_start).map(|(b, a)| b - a);
        if std::env::var_os("REFINE_CHECK").is_some() {
            // The result's terms by a fresh objective (no snapshots of earlier evaluations).
            let fresh = objective_on(&model, &topology);
            let f = fresh.terms(&r.params)?;
            let again = objective.terms(&r.params)?;
            println!(
                "  check: penet reported {:.5}, same objective again {:.5}, fresh objective {:.5}",
                r.after.penetration, again.penetration, f.penetration
            );
        }
        let share_before = common::deep_share(&model, &initial, 0.005);
        let share_after = common::deep_share(&model, &r.params, 0.005);
        let gaps_before = common::truth_gaps(&model, &truth, &initial);
        let gaps_after = common::truth_gaps(&model, &truth, &r.params);
        let gap_before = gaps_before.iter().copied().fold(0.0, f64::max);
        let gap_after = gaps_after.iter().copied().fold(0.0, f64::max);
        let within_before = common::share_within(&gaps_before, 0.02);
        let within_after = common::share_within(&gaps_after, 0.02);
        pair_shares.push((within_before, within_after));
        let (cd_before, root_before) = common::truth_errors(&model, &truth, &initial);
        let (cd_after, root_after) = common::truth_errors(&model, &truth, &r.params);
        let ok = share_after <= share_before / 10.0 && gap_after <= 0.02 && !r.kept_initial;
        passed += ok as usize;
        met_flags.push(ok);
        cds.push((cd_before, cd_after, root_before, root_after));
        let t = &r.timings;
        let n1 = r
            .iterations
            .iter()
            .filter(|i| i.phase == troupe_refine::Phase::Translation)
            .count();
        let n2 = r.iterations.len() - n1;
        println!(
            "scene {index} ({} pairs): deep share {:.4} -> {:.4}, worst gap {:.1} -> {:.1} cm, L_opt {:.1} -> {:.1} (contact {:.3} -> {:.3}, penet {:.4} -> {:.4}, reg {:.5} -> {:.5}){}",
            objective.pairs[0].entries.len(),
            share_before, share_after, gap_before * 100.0, gap_after * 100.0,
            r.l_opt_before, r.l_opt_after, r.before.contact, r.after.contact,
            r.before.penetration, r.after.penetration, r.before.regularisation, r.after.regularisation,
            if r.kept_initial { " KEPT INITIAL" } else { "" }
        );
        println!(
            "  must-show {}; truth pairs within 2 cm {within_before:.2} -> {within_after:.2} ({} pairs); chamfer to truth {cd_before:.2} -> {cd_after:.2} cm, root error {root_before:.2} -> {root_after:.2} cm",
            if ok { "MET" } else { "missed" },
            gaps_after.len()
        );
        println!(
            "  {:.0} ms total ({}): translation {:.0} ms ({n1} it), joint {:.0} ms ({n2} it, {:.1} ms/it); posing {:.0}, contact {:.0}, penetration {:.0}, derivatives {:.0}, solve {:.0} ms; {} evaluations ({} cut short, {:.0} ms)",
            t.total_ms,
            cpu_ms.map_or("cpu time unknown".into(), |c| format!("{c:.0} ms cpu")),
            t.translation_ms, t.joint_ms,
            if n2 > 0 { t.joint_ms / n2 as f64 } else { 0.0 },
            t.posing_ms, t.contact_ms, t.penetration_ms, t.derivatives_ms, t.solve_ms, t.evaluations, t.cut_short, t.cut_short_ms
        );
        if std::env::var_os("REFINE_TRACE").is_some() {
            for it in &r.iterations {
                println!(
                    "    {:?} {:>2}: objective {:.2}, contact {:.3}, penet {:.4}, reg {:.4}, damping {:.1e}, rejected {}, {:.0} ms",
                    it.phase, it.iteration, it.objective, it.terms.contact, it.terms.penetration,
                    it.terms.regularisation, it.damping, it.rejected, it.ms
                );
            }
        }
        for (k, (a, b)) in initial.iter().zip(&r.params).enumerate() {
            let ds: Vec<String> = a
                .shape
                .iter()
                .zip(&b.shape)
                .map(|(x, y)| format!("{:+.3}", y - x))
                .collect();
            let dt: f64 = (0..3)
                .map(|d| (b.translation[d] - a.translation[d]).powi(2))
                .sum::<f64>()
                .sqrt();
            println!(
                "  person {k}: shape change [{}], translation moved {:.1} cm",
                ds.join(" "),
                dt * 100.0
            );
        }
        totals.push(t.total_ms);
    }
    let n = cds.len().max(1) as f64;
    let mean = |k: usize| cds.iter().map(|c| [c.0, c.1, c.2, c.3][k]).sum::<f64>() / n;
    let pn = pair_shares.len().max(1) as f64;
    println!(
        "truth region pairs within 2 cm (mean share over scenes): {:.2} -> {:.2}",
        pair_shares.iter().map(|s| s.0).sum::<f64>() / pn,
        pair_shares.iter().map(|s| s.1).sum::<f64>() / pn
    );
    let met: String = met_flags
        .iter()
        .map(|&m| if m { 'y' } else { '.' })
        .collect();
    println!(
        "must-show met on {passed} / {scenes} ({met}); mean chamfer {:.2} -> {:.2} cm, mean root error {:.2} -> {:.2} cm",
        mean(0), mean(1), mean(2), mean(3)
    );
    totals.sort_by(|a, b| a.total_cmp(b));
    if !totals.is_empty() {
        println!(
            "total ms: median {:.0}, max {:.0} (goal: under 1000 ms for two 12k-vertex people)",
            totals[totals.len() / 2],
            totals[totals.len() - 1]
        );
    }
    Ok(())
}
