//! The two-phase minimisation of one group: translation by L_contact, then everything by L_opt,
//! with Levenberg-Marquardt steps that are accepted only when they lower the phase's exact
//! objective.

use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use troupe_body::BodyParams;

use crate::objective::{BodyState, Evaluation, Objective, ObjectiveError, TermMask, Terms};

/// Iteration limit and stopping tolerance of one phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhaseOptions {
    /// Most Levenberg-Marquardt iterations (accepted steps); 0 skips the phase.
    pub iterations: usize,
    /// Stop when the last 3 accepted steps together lowered the phase's objective by less than
    /// this fraction of it.
    pub tolerance: f64,
    /// Stop when the damping has to grow above this (no step lowers the objective).
    pub max_damping: f64,
}

impl Default for PhaseOptions {
    fn default() -> Self {
        Self {
            iterations: 20,
            tolerance: 1e-3,
            max_damping: 1e3,
        }
    }
}

/// Everything the optimiser needs besides the objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolveOptions {
    /// Phase 1: both people's translations by L_contact alone (the paper's first equation).
    pub translation: PhaseOptions,
    /// Phase 2: pose, shape and translation of everyone in the group by L_opt.
    pub joint: PhaseOptions,
    /// Smallest distance (metres) used when the L1 terms are reweighted into the Gauss-Newton
    /// model (`|d| <= |d0|/2 + |d|^2/(2 |d0|)`); the objective itself stays the exact L1 sum.
    pub distance_floor_m: f64,
    /// Initial Levenberg-Marquardt damping (relative to the model Hessian's diagonal).
    pub initial_damping: f64,
    /// Phase 1 minimises lambda_c L_contact + lambda_p L_penet instead of L_contact alone (the
    /// paper), so that the translations do not pull the people into each other.
    pub translation_penetration: bool,
    /// Phase 1 moves each root along its camera ray only (the translation scaled:
    /// `t <- (1 + s) t`, one value per person) instead of freely in 3D.
    pub translation_ray: bool,
    /// After an accepted step, up to this many tries of twice the step (kept while the exact
    /// objective keeps falling; the next iteration's first trial starts at half the length
    /// reached); 0: plain Levenberg-Marquardt.
    pub step_expansions: usize,
    /// Step expansion is tried only when the accepted step lowered the exact objective by at
    /// least this share of the decrease the optimiser's model predicted for it (a gain ratio);
    /// below it, a longer step almost never lowers the objective (measured, README). A very
    /// negative value (e.g. -1e300): always tried, as before this option.
    pub expansion_ratio: f64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            translation: PhaseOptions::default(),
            joint: PhaseOptions {
                iterations: 60,
                tolerance: 1e-2,
                ..PhaseOptions::default()
            },
            distance_floor_m: 0.005,
            initial_damping: 1e-3,
            translation_penetration: true,
            translation_ray: false,
            step_expansions: 3,
            expansion_ratio: 0.75,
        }
    }
}

/// Which phase an iteration belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Translation only, by L_contact.
    Translation,
    /// Everything, by L_opt.
    Joint,
}

/// One accepted (or final, rejected) iteration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IterationRecord {
    pub phase: Phase,
    /// Iteration within the phase, from 1.
    pub iteration: usize,
    /// The terms after the iteration (phase 1 evaluates only L_contact: the others are 0 there).
    pub terms: Terms,
    /// The phase's objective after the iteration (lambda_c L_contact in phase 1, L_opt in phase 2).
    pub objective: f64,
    /// Damping of the accepted step.
    pub damping: f64,
    /// Trial steps rejected before this one was accepted.
    pub rejected: usize,
    /// Milliseconds this iteration took.
    pub ms: f64,
}

/// Where the time went, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Timings {
    pub total_ms: f64,
    pub translation_ms: f64,
    pub joint_ms: f64,
    /// Posing the bodies (shape, skinning, face centres).
    pub posing_ms: f64,
    /// L_contact: closest face centres.
    pub contact_ms: f64,
    /// L_penet: signed-distance structures and closest points.
    pub penetration_ms: f64,
    /// Vertex Jacobians, gradients and model Hessians.
    pub derivatives_ms: f64,
    /// Solving the damped systems.
    pub solve_ms: f64,
    /// Objective evaluations (initial and trial points).
    pub evaluations: usize,
    /// Of those, trial points rejected before all of L_penet was computed, and their time (their
    /// contact and penetration work, not in `contact_ms` and `penetration_ms`).
    pub cut_short: usize,
    pub cut_short_ms: f64,
}

impl Timings {
    /// Adds `other`'s work (not its phase and total times).
    fn add(&mut self, other: &Timings) {
        self.posing_ms += other.posing_ms;
        self.contact_ms += other.contact_ms;
        self.penetration_ms += other.penetration_ms;
        self.derivatives_ms += other.derivatives_ms;
        self.solve_ms += other.solve_ms;
        self.evaluations += other.evaluations;
        self.cut_short += other.cut_short;
        self.cut_short_ms += other.cut_short_ms;
    }
}

/// The result of refining one group.
#[derive(Debug, Clone)]
pub struct GroupResult {
    /// Refined parameters, in the group's order.
    pub params: Vec<BodyParams>,
    /// L_opt's terms before and after.
    pub before: Terms,
    pub after: Terms,
    /// L_opt before and after (after <= before).
    pub l_opt_before: f64,
    pub l_opt_after: f64,
    /// Share of the group's vertices more than 5 mm inside another person of the group.
    pub deep_share_before: f64,
    pub deep_share_after: f64,
    /// Every accepted iteration of both phases.
    pub iterations: Vec<IterationRecord>,
    /// True when the optimised result had a higher L_opt than the input (possible only when phase 1,
    /// which minimises L_contact alone, raised L_penet more than phase 2 could win back), so the
    /// input was kept.
    pub kept_initial: bool,
    pub timings: Timings,
}

/// Each person's damped Levenberg-Marquardt step over `columns` (gradient and model Hessian per
/// person, row-major m x m). `ray`: the columns are the translation and the step is along the
/// person's camera ray (`dt = s t`).
fn damped_steps(
    derivatives: &[(Vec<f64>, Vec<f64>)],
    params: &[BodyParams],
    columns: &[usize],
    damping: f64,
    ray: bool,
) -> Vec<Vec<f64>> {
    let m = columns.len();
    derivatives
        .iter()
        .zip(params)
        .map(|((g, h), p)| {
            if ray {
                let u = p.translation;
                let gs: f64 = (0..3).map(|k| g[k] * u[k]).sum();
                let mut hs = 0.0;
                for r in 0..3 {
                    for c in 0..3 {
                        hs += u[r] * h[r * m + c] * u[c];
                    }
                }
                let step = -gs / (hs + damping * (hs + 1.0));
                let step = if step.is_finite() { step } else { 0.0 };
                return u.iter().map(|uk| step * uk).collect();
            }
            let mut a = DMatrix::from_row_slice(m, m, h);
            for k in 0..m {
                a[(k, k)] += damping * (h[k * m + k] + 1.0);
            }
            let b = -DVector::from_column_slice(g);
            let dx = match a.clone().cholesky() {
                Some(c) => c.solve(&b),
                None => a.lu().solve(&b).unwrap_or_else(|| DVector::zeros(m)),
            };
            dx.iter().copied().collect()
        })
        .collect()
}

/// Accepted steps over which the stopping gain is measured.
const STALL_WINDOW: usize = 3;

/// Depth above which a vertex counts in the penetration share (metres).
pub const DEEP_M: f64 = 0.005;

fn deep_share(eval: &Evaluation, people: usize, vertices: usize) -> f64 {
    let mut deep = vec![false; people * vertices];
    for v in &eval.inside {
        if v.depth > DEEP_M {
            deep[v.person * vertices + v.vertex as usize] = true;
        }
    }
    deep.iter().filter(|&&d| d).count() as f64 / (people * vertices).max(1) as f64
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

struct Run<'a, 'o> {
    objective: &'a Objective<'o>,
    options: &'a SolveOptions,
    timings: Timings,
}

impl Run<'_, '_> {
    fn states(
        &mut self,
        params: &[BodyParams],
        previous: Option<&[BodyState]>,
    ) -> Result<Vec<BodyState>, ObjectiveError> {
        let t = Instant::now();
        let s = self.objective.states(params, previous);
        self.timings.posing_ms += ms(t);
        s
    }

    fn evaluate(
        &mut self,
        states: &mut [BodyState],
        mask: TermMask,
    ) -> Result<Evaluation, ObjectiveError> {
        self.timings.evaluations += 1;
        let e = self.objective.evaluate(states, mask)?;
        self.count(&e);
        Ok(e)
    }

    /// A complete evaluation's contact and penetration time.
    fn count(&mut self, e: &Evaluation) {
        self.timings.contact_ms += e.contact_ms;
        self.timings.penetration_ms += e.penetration_ms;
    }

    /// [`Objective::evaluate_below`], timed.
    fn evaluate_below(
        &mut self,
        states: &mut [BodyState],
        mask: TermMask,
        limit: f64,
    ) -> Result<Option<Evaluation>, ObjectiveError> {
        self.timings.evaluations += 1;
        let t = Instant::now();
        let e = self.objective.evaluate_below(states, mask, limit)?;
        match &e {
            Some(e) => self.count(e),
            None => {
                self.timings.cut_short += 1;
                self.timings.cut_short_ms += ms(t);
            }
        }
        Ok(e)
    }

    /// The phase's objective: the weighted terms in `mask`.
    fn value(&self, terms: &Terms, mask: TermMask) -> f64 {
        terms.weighted(&self.objective.weights, mask)
    }

    /// Moves `params` by `scale` x `steps` (columns of each person) and keeps the move, with its
    /// states and evaluation, when it lowers the phase's exact objective below `current`.
    #[allow(clippy::too_many_arguments)]
    fn try_step(
        &mut self,
        params: &mut Vec<BodyParams>,
        states: &mut Vec<BodyState>,
        eval: &mut Evaluation,
        steps: &[Vec<f64>],
        scale: f64,
        columns: &[usize],
        mask: TermMask,
        current: f64,
    ) -> Result<Option<f64>, ObjectiveError> {
        let mut trial = params.clone();
        for (p, step) in trial.iter_mut().zip(steps) {
            let mut x = p.to_vector();
            for (&c, d) in columns.iter().zip(step) {
                x[c] += scale * d;
            }
            *p = BodyParams::from_vector(&x, p.body_pose.len(), p.shape.len())?;
        }
        let mut trial_states = self.states(&trial, Some(states))?;
        let Some(trial_eval) = self.evaluate_below(&mut trial_states, mask, current)? else {
            return Ok(None);
        };
        let value = self.value(&trial_eval.terms, mask);
        if value < current {
            // The states clamp the shape: keep their parameters.
            *params = trial_states.iter().map(|s| s.params.clone()).collect();
            *states = trial_states;
            *eval = trial_eval;
            Ok(Some(value))
        } else {
            Ok(None)
        }
    }

    /// Minimises the phase objective over `columns` of every person's parameters.
    #[allow(clippy::too_many_arguments)]
    fn phase(
        &mut self,
        phase: Phase,
        opts: PhaseOptions,
        mask: TermMask,
        columns: &[usize],
        params: &mut Vec<BodyParams>,
        states: &mut Vec<BodyState>,
        eval: &mut Evaluation,
        log: &mut Vec<IterationRecord>,
    ) -> Result<(), ObjectiveError> {
        let mut current = self.value(&eval.terms, mask);
        let mut history = vec![current];
        let mut damping = self.options.initial_damping;
        // Length of an iteration's first trial step, in multiples of the damped step.
        let mut reach = 1.0;
        let tc = self.objective.model.translation_column();
        let ray = phase == Phase::Translation
            && self.options.translation_ray
            && columns == [tc, tc + 1, tc + 2];
        for iteration in 1..=opts.iterations {
            let start = Instant::now();
            let t = Instant::now();
            let derivatives = self.objective.derivatives(
                states,
                eval,
                mask,
                self.options.distance_floor_m,
                columns,
            )?;
            self.timings.derivatives_ms += ms(t);
            let mut rejected = 0;
            let accepted = loop {
                if damping > opts.max_damping {
                    break None;
                }
                let t = Instant::now();
                let steps = damped_steps(&derivatives, params, columns, damping, ray);
                self.timings.solve_ms += ms(t);
                let Some(mut value) =
                    self.try_step(params, states, eval, &steps, reach, columns, mask, current)?
                else {
                    rejected += 1;
                    if reach > 1.0 {
                        reach = 1.0;
                    } else {
                        damping *= 4.0;
                    }
                    continue;
                };
                // The majoriser's steps are short (every L1 term and coupling bounded from
                // above): while the step is accepted, try it longer (2x, 4x, ... in all: each
                // try adds as much again as the step has gone so far). The next iteration
                // starts at half the length reached (at least the plain step).
                let mut gone = reach;
                // The model's predicted decrease of the step taken, and the exact one.
                let predicted: f64 = derivatives
                    .iter()
                    .zip(&steps)
                    .map(|((g, h), dx)| {
                        let m = dx.len();
                        let gd: f64 = g.iter().zip(dx).map(|(a, b)| a * b).sum();
                        let mut q = 0.0;
                        for r in 0..m {
                            for c in 0..m {
                                q += dx[r] * h[r * m + c] * dx[c];
                            }
                        }
                        -(reach * gd + 0.5 * reach * reach * q)
                    })
                    .sum();
                // Where the model predicted the decrease badly, a longer step almost never lowers
                // the objective (measured: README), so it is not tried.
                let ratio = (current - value) / predicted;
                let expansions = if ratio >= self.options.expansion_ratio {
                    self.options.step_expansions
                } else {
                    0
                };
                for _ in 0..expansions {
                    match self.try_step(params, states, eval, &steps, gone, columns, mask, value)? {
                        Some(v) => {
                            value = v;
                            gone *= 2.0;
                        }
                        None => break,
                    }
                }
                reach = (gone / 2.0).max(1.0);
                break Some(value);
            };
            let Some(value) = accepted else {
                break;
            };
            log.push(IterationRecord {
                phase,
                iteration,
                terms: eval.terms,
                objective: value,
                damping,
                rejected,
                ms: ms(start),
            });
            current = value;
            history.push(value);
            damping = (damping / 3.0).max(1e-9);
            // Stop when the last STALL_WINDOW accepted steps together gained less than
            // `tolerance` of the objective (one heavily damped step alone does not stop it).
            if history.len() > STALL_WINDOW {
                let gain = history[history.len() - 1 - STALL_WINDOW] - value;
                if gain <= opts.tolerance * value.abs() {
                    break;
                }
            }
        }
        Ok(())
    }
}

/// Refines one group: phase 1 moves the translations by L_contact, phase 2 everything by L_opt.
/// The result's L_opt is never above the input's.
pub fn refine_group(
    objective: &Objective,
    options: &SolveOptions,
) -> Result<GroupResult, ObjectiveError> {
    refine_group_with(objective, None, options)
}

/// [`refine_group`] with phase 1 on `translation_body`: the same people, signatures and weights on
/// a coarser topology of the same body model (e.g. the 1,229-vertex `collapse10pc`), whose
/// translations start phase 2 on `objective`'s body. Translations alone barely depend on the
/// surface's resolution, and the coarse body's evaluations cost a tenth. Before/after, the
/// shares and the never-worse guarantee are `objective`'s; phase 1's records are the coarse
/// objective's.
pub fn refine_group_with(
    objective: &Objective,
    translation_body: Option<&Objective>,
    options: &SolveOptions,
) -> Result<GroupResult, ObjectiveError> {
    let start = Instant::now();
    let mut run = Run {
        objective,
        options,
        timings: Timings::default(),
    };
    let people = objective.initial.len();
    let vertices = objective.model.vertex_count();
    let mut params = objective.initial.clone();
    let mut states = run.states(&params, None)?;
    let initial_eval = run.evaluate(&mut states, TermMask::ALL)?;
    let before = initial_eval.terms;
    let l_opt_before = before.total(&objective.weights);
    let deep_share_before = deep_share(&initial_eval, people, vertices);
    let mut log = Vec::new();

    let t = Instant::now();
    let tc = objective.model.translation_column();
    let mut eval = initial_eval;
    if options.translation.iterations > 0 && !objective.pairs.is_empty() {
        let mask = if options.translation_penetration {
            TermMask::CONTACT_PENETRATION
        } else {
            TermMask::CONTACT
        };
        match translation_body {
            None => {
                run.phase(
                    Phase::Translation,
                    options.translation,
                    mask,
                    &[tc, tc + 1, tc + 2],
                    &mut params,
                    &mut states,
                    &mut eval,
                    &mut log,
                )?;
            }
            Some(coarse) => {
                let mut coarse_run = Run {
                    objective: coarse,
                    options,
                    timings: Timings::default(),
                };
                let mut coarse_params = params.clone();
                let mut coarse_states = coarse_run.states(&coarse_params, None)?;
                let mut coarse_eval = coarse_run.evaluate(&mut coarse_states, mask)?;
                let ctc = coarse.model.translation_column();
                coarse_run.phase(
                    Phase::Translation,
                    options.translation,
                    mask,
                    &[ctc, ctc + 1, ctc + 2],
                    &mut coarse_params,
                    &mut coarse_states,
                    &mut coarse_eval,
                    &mut log,
                )?;
                for (p, c) in params.iter_mut().zip(&coarse_params) {
                    p.translation = c.translation;
                }
                states = run.states(&params, Some(&states))?;
                run.timings.add(&coarse_run.timings);
            }
        }
        eval = run.evaluate(&mut states, TermMask::ALL)?;
    }
    run.timings.translation_ms = ms(t);

    let t = Instant::now();
    let all: Vec<usize> = (0..objective.model.parameter_count()).collect();
    if options.joint.iterations > 0 {
        run.phase(
            Phase::Joint,
            options.joint,
            TermMask::ALL,
            &all,
            &mut params,
            &mut states,
            &mut eval,
            &mut log,
        )?;
    }
    run.timings.joint_ms = ms(t);

    let mut after = eval.terms;
    let mut l_opt_after = after.total(&objective.weights);
    let mut deep_share_after = deep_share(&eval, people, vertices);
    // NaN counts as worse.
    let kept_initial = !matches!(
        l_opt_after.partial_cmp(&l_opt_before),
        Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
    );
    if kept_initial {
        params = objective.initial.clone();
        after = before;
        l_opt_after = l_opt_before;
        deep_share_after = deep_share_before;
    }
    run.timings.total_ms = ms(start);
    Ok(GroupResult {
        params,
        before,
        after,
        l_opt_before,
        l_opt_after,
        deep_share_before,
        deep_share_after,
        iterations: log,
        kept_initial,
        timings: run.timings,
    })
}
