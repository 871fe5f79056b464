//! The encoder's frame loop: the decoder's syntax written frame by frame. A frame without a root
//! is coded as corrections of the previous world pose; a normalised frame writes its root and
//! leaf, then the cheaper of a reset (the leaf's own coefficients) and a carry (the coefficients
//! and extra integers that best move the previous pose to the target), each with the corrections
//! it needs.

use super::super::entropy::{Sink, COST_SECTIONS};
use super::super::geometry::{round_i64, Geometry, CODEC_RIDGE};
use super::super::stats::EscapeStats;
use super::super::syntax::{
    add_rows, after_corrections, coef_prediction, commit_model, commit_raw, extra_prediction,
    predict_model, previous_local, sink, write_corrections, write_mask, Contexts, Corrections,
    Frame, Params, Prev, State, S_COEF, S_LEAF, S_MASK, S_RAW, S_RESID, S_ROOT,
};
use super::corrections::{
    choose_corrections, choose_corrections_within, cost_estimate, Beat, Target,
};
use super::f32_spacing;
use super::prepare::Prepared;
use crate::model::linalg::{masked_least_squares, Basis};

/// What coding one block of frames wrote: its sections' bytes (one shared by every section, or
/// one per section), the bits each section took when the coder counts them, the escapes.
pub(super) struct Block {
    pub sections: Vec<Vec<u8>>,
    pub costs: Option<[f64; COST_SECTIONS]>,
    pub esc: EscapeStats,
}

/// Encodes frames `range` from a fresh state into `sinks` sinks (1: every section shares one).
pub(super) fn encode_frames<S: Sink>(
    g: &Geometry,
    prep: &Prepared,
    p: &Params,
    range: std::ops::Range<usize>,
    sinks: usize,
    mk: impl Fn() -> S,
) -> Block {
    let mut enc = FrameEncoder::new(g, prep, p, (0..sinks).map(|_| mk()).collect());
    for fr in range {
        enc.frame(fr);
    }
    let costs = enc.sinks[0].costs();
    Block {
        sections: enc.sinks.into_iter().map(|s| s.finish()).collect(),
        costs,
        esc: enc.esc,
    }
}

/// One way to code a normalised frame: reset or carry, its integers, its corrections, and the
/// rough cost the choice is made on.
struct Choice {
    reset: bool,
    q: Vec<i64>,
    u: Vec<i64>,
    corr: Corrections,
    cost: f64,
}

/// The encoder's side of the syntax: sinks, contexts, the decoder's state, and scratch.
struct FrameEncoder<'a, 'm, S> {
    g: &'a Geometry<'m>,
    prep: &'a Prepared,
    p: &'a Params,
    sinks: Vec<S>,
    cx: Contexts,
    st: State,
    esc: EscapeStats,
    prev_local: Vec<f64>,
    pred_q: Vec<i64>,
    ref_q: Vec<i64>,
    pred_u: Vec<i64>,
    /// The carry candidate's pose, and the reset candidate's (the chosen one's once chosen).
    x_carry: Vec<f64>,
    x_reset: Vec<f64>,
    delta: Vec<f64>,
    dc: Vec<f64>,
    de: Vec<f64>,
    zeros_u: Vec<i64>,
    /// Output rounding per coordinate: half the f32 spacing of the largest output, plus f64
    /// noise.
    coord_slack: f64,
}

impl<'a, 'm, S: Sink> FrameEncoder<'a, 'm, S> {
    fn new(g: &'a Geometry<'m>, prep: &'a Prepared, p: &'a Params, sinks: Vec<S>) -> Self {
        let (m, f, d, k) = (g.markers, g.f, g.d, g.k);
        FrameEncoder {
            g,
            prep,
            p,
            sinks,
            cx: Contexts::new(m, d, k, g.leaf_bits),
            st: State::new(m, d, k),
            esc: EscapeStats::default(),
            prev_local: vec![0.0f64; f],
            pred_q: vec![0i64; d],
            ref_q: vec![0i64; d],
            pred_u: vec![0i64; k],
            x_carry: vec![0.0f64; f],
            x_reset: vec![0.0f64; f],
            delta: vec![0.0f64; f],
            dc: vec![0.0f64; d],
            de: vec![0.0f64; k],
            zeros_u: vec![0i64; k],
            coord_slack: 0.5 * f32_spacing(prep.max_abs + 10.0 * p.tolerance)
                + 1e-9 * (prep.max_abs + 1.0),
        }
    }

    fn frame(&mut self, fr: usize) {
        let (m, f) = (self.g.markers, self.g.f);
        let prep = self.prep;
        let miss = &prep.missing[fr * m..(fr + 1) * m];
        // √(3·present) · per-coordinate slack, as slack.sqrt() * coord_slack.sqrt().
        let slack = self.coord_slack * (3 * miss.iter().filter(|&&v| !v).count()) as f64;
        write_mask(
            sink(&mut self.sinks, S_MASK),
            &mut self.cx,
            &mut self.st,
            miss,
        );
        let target = Target {
            pose: &prep.world[fr * f..(fr + 1) * f],
            world: &prep.world[fr * f..(fr + 1) * f],
            root: None,
            miss,
            slack: slack.sqrt() * self.coord_slack.sqrt(),
        };
        if prep.root_ok[fr] {
            self.model_frame(fr, target);
        } else {
            self.raw_frame(&target);
        }
    }

    /// A frame without a root: corrections of the previous decoded world pose.
    fn raw_frame(&mut self, target: &Target) {
        let p = self.p;
        let mut x = self.st.x_world.clone();
        let corr = choose_corrections(target, p.tolerance, p.s_w, p.hysteresis, &mut x);
        write_corrections(
            sink(&mut self.sinks, S_RAW),
            &mut self.cx.raw,
            &mut self.st,
            &corr,
            p.version,
        );
        after_corrections(&mut self.st, p, false, &corr, p.s_w, false);
        self.esc.raw_frames += 1;
        self.esc.raw_markers += corr.len();
        commit_raw(&mut self.st, &x);
    }

    /// A normalised frame; `world` is its target in world coordinates.
    fn model_frame(&mut self, fr: usize, world: Target) {
        let (g, prep, p) = (self.g, self.prep, self.p);
        let f = g.f;
        let leaf = prep.leaf[fr];
        self.write_root_and_leaf(fr, leaf);
        let root = &prep.roots[fr];
        previous_local(&self.st, root, &mut self.prev_local);
        coef_prediction(
            g,
            &self.st,
            p,
            leaf,
            &self.prev_local,
            &mut self.pred_q,
            &mut self.ref_q,
        );
        let same = self.st.prev == Prev::Model(leaf);
        let target = Target {
            pose: &prep.local[fr * f..(fr + 1) * f],
            root: Some(root),
            ..world
        };
        // A carry that needs no correction is taken without trying a reset (which rarely wins
        // then, and costs as much to try).
        let best = if self.st.prev == Prev::None {
            self.reset_choice(fr, leaf, &target, f64::INFINITY)
                .expect("a reset within an infinite cost")
        } else {
            let carry = self.carry_choice(leaf, &target);
            let reset = if carry.corr.is_empty() {
                None
            } else {
                self.reset_choice(fr, leaf, &target, carry.cost)
            };
            let best = match reset {
                Some(r) if r.cost <= carry.cost => r,
                _ => {
                    std::mem::swap(&mut self.x_carry, &mut self.x_reset);
                    carry
                }
            };
            sink(&mut self.sinks, S_RESID).bit(&mut self.cx.reset[same as usize], best.reset);
            best
        };
        self.write_choice(fr, leaf, same, best);
    }

    fn write_root_and_leaf(&mut self, fr: usize, leaf: u32) {
        let rq = self.prep.root_q[fr];
        let rp = self.st.root_prediction(self.p.root_order);
        for ch in 0..4 {
            sink(&mut self.sinks, S_ROOT).int(&mut self.cx.root[ch], rq[ch] - rp[ch]);
        }
        let fresh = (self.st.coef_run <= 1) as usize;
        let leaf_bits = self.g.leaf_bits;
        let s = sink(&mut self.sinks, S_LEAF);
        match self.st.prev {
            Prev::Model(l) => {
                s.bit(&mut self.cx.leaf_same[fresh], l != leaf);
                if l != leaf {
                    s.symbol(&mut self.cx.leaf_tree, leaf_bits, leaf);
                }
            }
            _ => s.symbol(&mut self.cx.leaf_tree, leaf_bits, leaf),
        }
    }

    /// Reset: the leaf's own coefficients, into `x_reset`; `None` when it is sure to cost more
    /// than `beat` (it could not be chosen: the same choice as trying it in full): when its
    /// integers alone do (its corrections only add to its cost), before its prediction, or
    /// when with the corrections it must make they do ([`choose_corrections_within`]), before
    /// they are all chosen. Most frames of a held-out take end there: a leaf's own pose misses
    /// it by far more than ε, so a reset needs most markers corrected (07_01 and 07_12 at
    /// 30 fps: 142 of 143 resets tried lost).
    fn reset_choice(&mut self, fr: usize, leaf: u32, target: &Target, beat: f64) -> Option<Choice> {
        let (g, p, d) = (self.g, self.p, self.g.d);
        let q_reset: Vec<i64> = self.prep.coef[fr * d..(fr + 1) * d]
            .iter()
            .map(|&c| round_i64(c / p.s_c))
            .collect();
        let dq: Vec<i64> = q_reset
            .iter()
            .zip(&self.pred_q)
            .map(|(a, b)| a - b)
            .collect();
        let ints = cost_estimate(&Vec::new(), &dq);
        if ints > beat {
            return None;
        }
        let fr_reset = Frame {
            leaf,
            reset: true,
            q: &q_reset,
            ref_q: &self.ref_q,
            u: &self.zeros_u,
        };
        predict_model(
            g,
            &self.st,
            p,
            &fr_reset,
            &self.prev_local,
            &mut self.x_reset,
        );
        let corr = choose_corrections_within(
            target,
            p.tolerance,
            p.s_r,
            p.hysteresis,
            &mut self.x_reset,
            Beat { ints, beat },
        )?;
        let cost = cost_estimate(&corr, &dq);
        Some(Choice {
            reset: true,
            q: q_reset,
            u: self.zeros_u.clone(),
            corr,
            cost,
        })
    }

    /// Carry: the coefficients that best move the previous pose (plus drift) to the target, then
    /// the extra integers for what the leaf's subspace cannot hold; into `x_carry`.
    fn carry_choice(&mut self, leaf: u32, target: &Target) -> Choice {
        let (g, p) = (self.g, self.p);
        for ((o, &t), (&x, &v)) in self
            .delta
            .iter_mut()
            .zip(target.pose)
            .zip(self.prev_local.iter().zip(&self.st.vel))
        {
            *o = t - x - v;
        }
        let (_, basis) = g.leaf(leaf);
        let leaf_basis = Basis {
            rows: basis,
            f: g.f,
            orthonormal: true,
            chol: None,
            ridge: CODEC_RIDGE,
        };
        masked_least_squares(&leaf_basis, &self.delta, target.miss, &mut self.dc);
        let q_carry: Vec<i64> = self
            .ref_q
            .iter()
            .zip(&self.dc)
            .map(|(&r, &c)| r + round_i64(c / p.s_c))
            .collect();
        let u = self.extra_integers(basis, &q_carry, target.miss);
        let fr_carry = Frame {
            leaf,
            reset: false,
            q: &q_carry,
            ref_q: &self.ref_q,
            u: &u,
        };
        predict_model(
            g,
            &self.st,
            p,
            &fr_carry,
            &self.prev_local,
            &mut self.x_carry,
        );
        let corr = choose_corrections(target, p.tolerance, p.s_r, p.hysteresis, &mut self.x_carry);
        extra_prediction(&self.st, p, &mut self.pred_u);
        let ints: Vec<i64> = q_carry
            .iter()
            .zip(&self.pred_q)
            .map(|(a, b)| a - b)
            .chain(u.iter().zip(&self.pred_u).map(|(a, b)| a - b))
            .collect();
        let cost = cost_estimate(&corr, &ints) + 0.1;
        Choice {
            reset: false,
            q: q_carry,
            u,
            corr,
            cost,
        }
    }

    /// The extra integers of a carry frame: what is left of `delta` once the leaf's quantised
    /// coefficients `q_carry` have moved the pose, fitted on the take's extra vectors.
    fn extra_integers(&mut self, basis: &[f32], q_carry: &[i64], miss: &[bool]) -> Vec<i64> {
        let (g, p) = (self.g, self.p);
        let mut u = self.zeros_u.clone();
        if g.k == 0 {
            return u;
        }
        let dcq: Vec<f64> = q_carry
            .iter()
            .zip(&self.ref_q)
            .map(|(&a, &b)| (a - b) as f64 * p.s_c)
            .collect();
        let mut moved = vec![0.0f64; g.f];
        add_rows(basis, &dcq, &mut moved);
        for (o, mv) in self.delta.iter_mut().zip(&moved) {
            *o -= mv;
        }
        let extra = Basis {
            rows: &g.extra[..],
            f: g.f,
            orthonormal: false,
            chol: Some(&g.extra_chol),
            ridge: CODEC_RIDGE,
        };
        masked_least_squares(&extra, &self.delta, miss, &mut self.de);
        for (o, &c) in u.iter_mut().zip(&self.de) {
            *o = round_i64(c / p.s_e);
        }
        u
    }

    /// Writes the chosen frame's integers and corrections and commits it (its pose is in
    /// `x_reset`).
    fn write_choice(&mut self, fr: usize, leaf: u32, same: bool, best: Choice) {
        let (p, d, k) = (self.p, self.g.d, self.g.k);
        let Choice {
            reset, q, u, corr, ..
        } = best;
        for i in 0..d {
            sink(&mut self.sinks, S_COEF).int(
                &mut self.cx.coef[i][(!same) as usize],
                q[i] - self.pred_q[i],
            );
        }
        if !reset {
            extra_prediction(&self.st, p, &mut self.pred_u);
            for i in 0..k {
                sink(&mut self.sinks, S_COEF).int(&mut self.cx.extra[i], u[i] - self.pred_u[i]);
            }
            if k > 0 {
                self.esc.extra_coefficient_frames += 1;
            }
        }
        write_corrections(
            sink(&mut self.sinks, S_RESID),
            &mut self.cx.resid,
            &mut self.st,
            &corr,
            p.version,
        );
        after_corrections(&mut self.st, p, reset, &corr, p.s_r, true);
        if reset && self.st.prev != Prev::None {
            self.esc.resets += 1;
        }
        if !corr.is_empty() {
            self.esc.residual_frames += 1;
            self.esc.residual_markers += corr.len();
        }
        let frame = Frame {
            leaf,
            reset,
            q: &q,
            ref_q: &self.ref_q,
            u: &u,
        };
        commit_model(
            &mut self.st,
            &frame,
            self.prep.root_q[fr],
            &self.prep.roots[fr],
            &self.x_reset,
        );
    }
}
