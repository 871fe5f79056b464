//! [`super::Smoothing::Time`]: estimates from principal markers smoothed across the frames
//! where the tree's leaf changes, within runs of consecutive estimated frames.
//!
//! The principal function is [`estimate`]; [`Smoother`] is the local linear fit it uses, over a
//! bell-shaped [`Kernel`] whose sums cost three running sums per frame whatever its width.

use super::{Correction, Predictor, CHUNK, JUMP_MM_PER_S, MAX_SMOOTHING_FRAMES, SMOOTHING_SECONDS};
use crate::model::{Model, NormalisedTake};
use rayon::prelude::*;

/// Whether a principal marker of `take` moves faster than [`JUMP_MM_PER_S`] from frame
/// `fr − 1` to `fr` (`fr ≥ 1`, both frames estimated).
fn principal_jump(model: &Model, take: &NormalisedTake, fr: usize) -> bool {
    let step = JUMP_MM_PER_S / take.fps;
    let step2 = (step * step) as f32;
    let (a, b) = (take.pose(fr - 1), take.pose(fr));
    model.principal_markers.iter().any(|&p| {
        (3 * p..3 * p + 3)
            .map(|c| (a[c] - b[c]).powi(2))
            .sum::<f32>()
            > step2
    })
}

/// Per frame, whether a principal marker jumps into it from the frame before (both
/// estimated: [`principal_jump`]), in parallel (the serial scan was 1.7% of a profile of the
/// four estimates, on one core).
fn jumps(model: &Model, take: &NormalisedTake, leaves: &[Option<u32>]) -> Vec<bool> {
    (0..leaves.len())
        .into_par_iter()
        .with_min_len(CHUNK)
        .map(|fr| {
            fr > 0
                && leaves[fr].is_some()
                && leaves[fr - 1].is_some()
                && principal_jump(model, take, fr)
        })
        .collect()
}

/// Runs of consecutive estimated frames (`leaves[fr]` is `Some`): per frame, its run's first
/// frame and the frame after its last (`(0, 0)` for a frame not estimated). A run also ends
/// before a frame `fr` where `jump(fr)` says the motion jumps from `fr − 1`.
fn runs(leaves: &[Option<u32>], jump: impl Fn(usize) -> bool) -> Vec<(usize, usize)> {
    let n = leaves.len();
    let mut out = vec![(0, 0); n];
    let mut fr = 0;
    while fr < n {
        if leaves[fr].is_none() {
            fr += 1;
            continue;
        }
        let start = fr;
        fr += 1;
        while fr < n && leaves[fr].is_some() && !jump(fr) {
            fr += 1;
        }
        out[start..fr].fill((start, fr));
    }
    out
}

/// Per frame, the stretch of frames of its run (from [`runs`]) classified into its leaf: its
/// first frame and the frame after its last.
fn same_leaf(leaves: &[Option<u32>], runs: &[(usize, usize)]) -> Vec<(usize, usize)> {
    let n = leaves.len();
    let mut out = vec![(0, 0); n];
    let mut fr = 0;
    while fr < n {
        let start = fr;
        fr += 1;
        while fr < n && runs[fr] == runs[start] && leaves[fr] == leaves[start] {
            fr += 1;
        }
        out[start..fr].fill((start, fr));
    }
    out
}

/// The runs of `take`'s estimated frames (broken at jumps of a principal marker) and each
/// frame's stretch of its leaf within its run: [`runs`] and [`same_leaf`].
#[cfg(test)]
type Stretches = (Vec<(usize, usize)>, Vec<(usize, usize)>);

/// The [`Stretches`] of `take`'s frames, `leaves` their leaves, serially (the reference;
/// [`estimate`] finds the jumps in parallel).
#[cfg(test)]
fn stretches(model: &Model, take: &NormalisedTake, leaves: &[Option<u32>]) -> Stretches {
    let runs = runs(leaves, |fr| principal_jump(model, take, fr));
    let same = same_leaf(leaves, &runs);
    (runs, same)
}

/// The kernel of [`super::Smoothing::Time`]: three boxes of half-widths `boxes` convolved (a
/// quadratic B-spline's bell, close to a Gaussian), `σ² = Σ h(h + 1)/3` frames², so that its
/// sums over a window cost three running sums, whatever its width.
struct Kernel {
    boxes: [usize; 3],
    /// Half the support: `Σ boxes`.
    half: usize,
    /// The kernel at distance `0..=half` from its centre (unnormalised: counts).
    weights: Vec<f64>,
}

impl Kernel {
    /// The near-equal boxes whose σ is nearest `sigma` frames.
    fn new(sigma: f64) -> Kernel {
        let var = |b: [usize; 3]| b.iter().map(|&h| (h * (h + 1)) as f64 / 3.0).sum::<f64>();
        let target = sigma * sigma;
        let mut boxes = [0; 3];
        for h in 0.. {
            for b in [[h, h, h], [h, h, h + 1], [h, h + 1, h + 1]] {
                if (var(b) - target).abs() < (var(boxes) - target).abs() {
                    boxes = b;
                }
            }
            if var([h, h, h]) >= target {
                break;
            }
        }
        let mut k = vec![1f64];
        for &h in &boxes {
            let mut next = vec![0f64; k.len() + 2 * h];
            for (i, &v) in k.iter().enumerate() {
                for o in &mut next[i..i + 2 * h + 1] {
                    *o += v;
                }
            }
            k = next;
        }
        let half = boxes.iter().sum();
        Kernel {
            boxes,
            half,
            weights: k[half..].to_vec(),
        }
    }

    /// `S(x)` at the frames `t0..t0 + rows.len() / f` (the kernel's sum of the rows of `src`
    /// around each, over its total; `src`'s first row is frame `base`): every one must have its
    /// whole support inside its run. Three running sums, in one pass ([`box_sums`]).
    #[allow(clippy::too_many_arguments)]
    fn smooth_inside(
        &self,
        src: &[f32],
        base: usize,
        f: usize,
        t0: usize,
        rows: &mut [f32],
        scratch: &mut [Vec<f32>; 2],
    ) {
        let n = rows.len() / f;
        let h = self.half;
        let input = &src[(t0 - h - base) * f..(t0 + n + h - base) * f];
        let scale = 1.0
            / self
                .boxes
                .iter()
                .map(|&h| (2 * h + 1) as f32)
                .product::<f32>();
        box_sums(input, f, self.boxes, scale, rows, scratch);
    }
}

/// Three running sums of half-widths `boxes` of `input` (rows of `f` values), the third times
/// `scale`, into `rows` (`2 Σ boxes` rows fewer than `input`): what [`running_sum`] three times
/// over gives, bit for bit (the same additions in the same order), in one pass, each stage's
/// last rows kept in a ring of its own (`scratch`) instead of a chunk-sized buffer written and
/// read again. With AVX2 where the processor has it.
fn box_sums(
    input: &[f32],
    f: usize,
    boxes: [usize; 3],
    scale: f32,
    rows: &mut [f32],
    scratch: &mut [Vec<f32>; 2],
) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor reports AVX2.
        unsafe { box_sums_avx2(input, f, boxes, scale, rows, scratch) };
        return;
    }
    box_sums_portable(input, f, boxes, scale, rows, scratch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn box_sums_avx2(
    input: &[f32],
    f: usize,
    boxes: [usize; 3],
    scale: f32,
    rows: &mut [f32],
    scratch: &mut [Vec<f32>; 2],
) {
    box_sums_portable(input, f, boxes, scale, rows, scratch)
}

#[inline(always)]
fn box_sums_portable(
    input: &[f32],
    f: usize,
    boxes: [usize; 3],
    scale: f32,
    rows: &mut [f32],
    scratch: &mut [Vec<f32>; 2],
) {
    let w = boxes.map(|h| 2 * h + 1);
    let n = input.len() / f.max(1);
    if f == 0 || n + 3 < w.iter().sum::<usize>() {
        return;
    }
    // scratch[0]: the three sums; scratch[1]: the rings of stage 1's and stage 2's outputs,
    // the last `w[1]` and `w[2]` rows (stage 2 and 3 subtract the row that leaves them).
    let [accs, rings] = scratch;
    accs.clear();
    accs.resize(3 * f, 0.0);
    rings.clear();
    rings.resize((w[1] + w[2]) * f, 0.0);
    let (a1, rest) = accs.split_at_mut(f);
    let (a2, a3) = rest.split_at_mut(f);
    let (r1, r2) = rings.split_at_mut(w[1] * f);
    let (mut seen2, mut seen3, mut out) = (0usize, 0usize, 0usize);
    let total = rows.len() / f;
    for i in 0..n {
        // Stage 1: the sum of input rows `i + 1 − w[0] ..= i`.
        let new = &input[i * f..(i + 1) * f];
        if i < w[0] {
            add(a1, new);
        } else {
            slide(a1, new, &input[(i - w[0]) * f..(i - w[0] + 1) * f]);
        }
        if i + 1 < w[0] {
            continue;
        }
        // Stage 2 takes stage 1's row, stage 3 stage 2's.
        if !stage(a2, a1, r1, w[1], &mut seen2) {
            continue;
        }
        if !stage(a3, a2, r2, w[2], &mut seen3) || out >= total {
            continue;
        }
        for (o, &v) in rows[out * f..(out + 1) * f].iter_mut().zip(a3.iter()) {
            *o = v * scale;
        }
        out += 1;
    }
}

/// One running sum over the rows fed to it (`row`, the `seen`-th): `acc` is the sum of the last
/// `w` (`ring` holds them); whether it is full yet.
#[inline(always)]
fn stage(acc: &mut [f32], row: &[f32], ring: &mut [f32], w: usize, seen: &mut usize) -> bool {
    let f = row.len();
    let slot = &mut ring[(*seen % w) * f..(*seen % w + 1) * f];
    if *seen < w {
        add(acc, row);
    } else {
        // `slot` holds the row `w` back, the one that leaves the sum.
        slide(acc, row, slot);
    }
    slot.copy_from_slice(row);
    *seen += 1;
    *seen >= w
}

#[inline(always)]
fn add(acc: &mut [f32], row: &[f32]) {
    for (a, &v) in acc.iter_mut().zip(row) {
        *a += v;
    }
}

#[inline(always)]
fn slide(acc: &mut [f32], new: &[f32], old: &[f32]) {
    for ((a, &x), &y) in acc.iter_mut().zip(new).zip(old) {
        *a += x - y;
    }
}

/// `out[i] = Σ input[i..=i + 2h]` over rows of `f` values (`out` has `2h` rows fewer): the
/// three-pass form [`box_sums`] is held to. A chunk's running sum spans at most a few hundred
/// rows, so `f32` loses under 0.01 mm.
#[cfg(test)]
fn running_sum(input: &[f32], f: usize, h: usize, out: &mut Vec<f32>) {
    let n = input.len() / f;
    let w = 2 * h + 1;
    out.clear();
    if n < w {
        return;
    }
    let mut acc = vec![0f32; f];
    for row in input[..w * f].chunks_exact(f) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += v;
        }
    }
    out.extend_from_slice(&acc);
    for i in 1..=n - w {
        let (new, old) = (
            &input[(i + w - 1) * f..(i + w) * f],
            &input[(i - 1) * f..i * f],
        );
        for ((a, &x), &y) in acc.iter_mut().zip(new).zip(old) {
            *a += x - y;
        }
        out.extend_from_slice(&acc);
    }
}

/// `S` of [`super::Smoothing::Time`] on the runs of a take: at each frame, the local linear fit
/// with the kernel's weights over the frames of its run within the kernel's support.
struct Smoother<'a> {
    kernel: Kernel,
    /// From [`runs`].
    runs: &'a [(usize, usize)],
}

impl Smoother<'_> {
    /// The frames of `t`'s run within the kernel's support around it.
    fn window(&self, t: usize) -> std::ops::Range<usize> {
        let (start, end) = self.runs[t];
        let h = self.kernel.half;
        t.saturating_sub(h).max(start)..(t + h + 1).min(end)
    }

    /// Whether another leaf than `t`'s is within its window (`same`: from [`same_leaf`]); else
    /// the update of [`super::Smoothing::Time`] is nought.
    fn near_switch(&self, t: usize, same: &[(usize, usize)]) -> bool {
        let w = self.window(t);
        w.len() >= 2 && (w.start < same[t].0 || w.end > same[t].1)
    }

    /// Whether the kernel's whole support around `t` lies in its run.
    fn inside(&self, t: usize) -> bool {
        self.window(t).len() == 2 * self.kernel.half + 1
    }

    /// `S(src)` (`src`: rows of `f` values, the first frame `base`'s, holding every frame of
    /// the runs within the kernel's support of `frames`) at the frames of `frames` for which
    /// `want` holds, into the rows of `sm` (`frames.len() × f`; other rows are left
    /// unspecified). A frame whose run is one frame is its own value. Inside a run, three
    /// running sums; near its ends, the weights of [`local_linear_weights`].
    #[allow(clippy::too_many_arguments)]
    fn smooth(
        &self,
        src: &[f32],
        base: usize,
        f: usize,
        frames: std::ops::Range<usize>,
        want: impl Fn(usize) -> bool,
        sm: &mut Vec<f32>,
        scratch: &mut [Vec<f32>; 2],
    ) {
        let c0 = frames.start;
        sm.clear();
        sm.resize(frames.len() * f, 0.0);
        let mut t = c0;
        while t < frames.end {
            if !self.inside(t) {
                if want(t) {
                    let row = &mut sm[(t - c0) * f..(t - c0 + 1) * f];
                    let window = self.window(t);
                    let w = local_linear_weights(&self.kernel.weights, t, window.clone());
                    for (j, &wj) in window.zip(&w) {
                        for (o, &x) in row.iter_mut().zip(&src[(j - base) * f..(j - base + 1) * f])
                        {
                            *o += wj * x;
                        }
                    }
                }
                t += 1;
                continue;
            }
            // A stretch of frames inside one run.
            let start = t;
            while t < frames.end && self.inside(t) && self.runs[t] == self.runs[start] {
                t += 1;
            }
            if (start..t).any(&want) {
                let rows = &mut sm[(start - c0) * f..(t - c0) * f];
                self.kernel
                    .smooth_inside(src, base, f, start, rows, scratch);
            }
        }
    }
}

/// Every classifiable frame of `take` estimated by `predict` with [`super::Smoothing::Time`],
/// into `poses` (`frames × f`, principal markers as measured, zeros where a frame is not
/// estimated) and `leaves`; `false` (nothing written) where the take's rate gives no kernel.
///
/// In passes, each parallel over frames: classify every frame (the switches are known before
/// any map is applied) and smooth the principal features `S(s)` at the frames near a switch;
/// map every frame, and at those frames also `e − T(S(s))`, which the maps and corrections,
/// being affine, give as the map's slope times `s − S(s)` (read with the same weights as `e`);
/// then `S(e)` plus that. So `e + S(e) − T(S(s))` costs one pass over the leaf's weights per
/// frame, not two, and rounds differently from adding the three (within 1e-4 mm).
pub(super) fn estimate<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    predict: &Predictor<C>,
    poses: &mut [f32],
    leaves: &mut [Option<u32>],
) -> bool {
    let f = model.features();
    let pf = &model.tree.principal_features;
    let p = pf.len();
    let n = take.frames();
    let sigma = (SMOOTHING_SECONDS * take.fps).min(MAX_SMOOTHING_FRAMES);
    if !(sigma.is_finite() && sigma > 0.0) || f == 0 || p == 0 {
        return false;
    }
    let kernel = Kernel::new(sigma);
    if kernel.half == 0 {
        return false;
    }
    // The principal features and leaf of every classifiable frame.
    let mut s = vec![0f32; n * p];
    s.par_chunks_mut(p * CHUNK)
        .zip(leaves.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (rows, lv))| {
            for (k, (row, leaf)) in rows.chunks_mut(p).zip(lv.iter_mut()).enumerate() {
                let fr = c * CHUNK + k;
                if model.classifiable(take, fr) {
                    let pose = take.pose(fr);
                    for (o, &col) in row.iter_mut().zip(pf) {
                        *o = pose[col];
                    }
                    *leaf = Some(predict.leaf(row));
                }
            }
        });
    let leaves: &[Option<u32>] = leaves;
    let jumps = jumps(model, take, leaves);
    let runs = runs(leaves, |fr| jumps[fr]);
    let same = same_leaf(leaves, &runs);
    let smoother = Smoother {
        kernel,
        runs: &runs,
    };
    let switch = |t: usize| smoother.near_switch(t, &same);
    // Per chunk, with the frames within the kernel's reach either side: S(s) at the chunk's
    // frames near a switch, e at every frame, e − T(S(s)) at those frames, then S(e) plus that,
    // in one parallel pass. Everything a chunk
    // needs is its own (the few frames either side mapped twice, by it and its neighbour, the
    // same way), so no take-sized buffer beyond the answer.
    let h = smoother.kernel.half;
    poses.par_chunks_mut(f * CHUNK).enumerate().for_each_init(
        || {
            let v = Vec::new;
            (v(), v(), v(), v(), [v(), v()])
        },
        |(e, near, sm, smoothed_s, scratch), (c, out)| {
            let frames = c * CHUNK..c * CHUNK + out.len() / f;
            let reach = frames.start.saturating_sub(h)..(frames.end + h).min(n);
            let any = frames.clone().any(switch);
            let mapped = if any { reach.clone() } else { frames.clone() };
            // Every row of `e` is written below (a frame not estimated as zeros); `near` is
            // read only at the frames near a switch, which write it: neither is cleared first.
            e.resize(mapped.len() * f, 0.0);
            near.resize(if any { out.len() } else { 0 }, 0.0);
            if any {
                smoother.smooth(&s, 0, p, frames.clone(), switch, smoothed_s, scratch);
            }
            for (t, row) in mapped.clone().zip(e.chunks_mut(f)) {
                let Some(leaf) = leaves[t] else {
                    row.fill(0.0);
                    continue;
                };
                let st = &s[t * p..(t + 1) * p];
                if any && frames.contains(&t) && switch(t) {
                    let k = t - frames.start;
                    let ss = &smoothed_s[k * p..(k + 1) * p];
                    let drow = &mut near[k * f..(k + 1) * f];
                    predict.predict_with_difference(st, ss, leaf, row, drow);
                } else {
                    predict.predict(st, Some(leaf), row);
                }
                for (&col, &v) in pf.iter().zip(st) {
                    row[col] = v;
                }
            }
            let own = (frames.start - mapped.start) * f;
            if !any {
                out.copy_from_slice(&e[own..own + out.len()]);
                return;
            }
            smoother.smooth(e, mapped.start, f, frames.clone(), switch, sm, scratch);
            for (k, (t, row)) in frames.clone().zip(out.chunks_mut(f)).enumerate() {
                let at = k * f..(k + 1) * f;
                if !switch(t) {
                    row.copy_from_slice(&e[own + at.start..own + at.end]);
                    continue;
                }
                for ((o, &sv), &dv) in row.iter_mut().zip(&sm[at.clone()]).zip(&near[at]) {
                    *o = sv + dv;
                }
                for (&col, &v) in pf.iter().zip(&s[t * p..(t + 1) * p]) {
                    row[col] = v;
                }
            }
        },
    );
    true
}

/// The weights `w_j` (frames `window`) of a local linear least-squares fit at frame `t` with
/// kernel weights `g[|j − t|]`: the fit's value at `t` is `Σ w_j x_j`. They sum to 1 and give
/// any straight line back exactly; over one frame, its value.
fn local_linear_weights(g: &[f64], t: usize, window: std::ops::Range<usize>) -> Vec<f32> {
    let (lo, hi) = (window.start, window.end);
    let d = |j: usize| j as f64 - t as f64;
    let (mut s0, mut s1, mut s2) = (0f64, 0f64, 0f64);
    for j in lo..hi {
        let w = g[t.abs_diff(j)];
        s0 += w;
        s1 += w * d(j);
        s2 += w * d(j) * d(j);
    }
    let det = s0 * s2 - s1 * s1;
    (lo..hi)
        .map(|j| {
            let w = g[t.abs_diff(j)];
            if det > 1e-9 * s0 * s0 {
                (w * (s2 - s1 * d(j)) / det) as f32
            } else {
                (w / s0) as f32
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::{
        from_principal_opts, BoneLengths, Correction, Estimated, Options, Smoothing,
    };
    use super::*;
    use crate::estimate::estimate_take;
    use crate::model::performer::synthetic::take;
    use crate::model::{self, rigid, NoProgress, TrainConfig, TrainingSet};
    use crate::take::Take;

    /// The estimate over time as first written (issue 25), the reference the fast path is held
    /// to: `e + S(e) − T(S(s))` with a second map per frame near a switch, after `poses` (the
    /// frames' estimates, principal markers as measured) are made.
    pub(crate) fn over_time_reference<C: Correction + ?Sized>(
        model: &Model,
        take: &NormalisedTake,
        predict: &Predictor<C>,
        poses: &mut [f32],
        leaves: &[Option<u32>],
    ) {
        let f = model.features();
        let sigma = (SMOOTHING_SECONDS * take.fps).min(MAX_SMOOTHING_FRAMES);
        if !(sigma.is_finite() && sigma > 0.0) || f == 0 {
            return;
        }
        let kernel = Kernel::new(sigma);
        if kernel.half == 0 {
            return;
        }
        let (runs, same) = stretches(model, take, leaves);
        let smoother = Smoother {
            kernel,
            runs: &runs,
        };
        let switch = |t: usize| smoother.near_switch(t, &same);
        let pf = &model.tree.principal_features;
        let src = poses.to_vec();
        let (mut sm, mut scratch, mut s, mut p) = (
            Vec::new(),
            [Vec::new(), Vec::new()],
            Vec::new(),
            vec![0f32; f],
        );
        for (c, out) in poses.chunks_mut(f * CHUNK).enumerate() {
            let frames = c * CHUNK..c * CHUNK + out.len() / f;
            smoother.smooth(&src, 0, f, frames.clone(), switch, &mut sm, &mut scratch);
            for ((t, row), smoothed) in frames.zip(out.chunks_mut(f)).zip(sm.chunks(f)) {
                if !switch(t) {
                    continue;
                }
                s.clear();
                s.extend(pf.iter().map(|&col| smoothed[col]));
                predict.predict(&s, leaves[t], &mut p);
                for ((o, &sv), &pv) in row.iter_mut().zip(smoothed).zip(p.iter()) {
                    *o += sv - pv;
                }
                for &col in pf {
                    row[col] = src[t * f + col];
                }
            }
        }
    }

    /// `S(src)` at every frame of a run (`src` where a frame is in none).
    fn smoothed(src: &[f32], f: usize, runs: &[(usize, usize)], sigma: f64) -> Vec<f32> {
        let smoother = Smoother {
            kernel: Kernel::new(sigma),
            runs,
        };
        let in_run = |t: usize| runs[t].1 > runs[t].0;
        let mut out = Vec::new();
        let n = runs.len();
        smoother.smooth(
            src,
            0,
            f,
            0..n,
            in_run,
            &mut out,
            &mut [Vec::new(), Vec::new()],
        );
        for t in (0..n).filter(|&t| !in_run(t)) {
            out[t * f..(t + 1) * f].copy_from_slice(&src[t * f..(t + 1) * f]);
        }
        out
    }

    #[test]
    fn the_kernel_has_the_asked_width_and_its_running_sums_are_its_weights() {
        for sigma in [0.9, 2.4, 4.8, 9.6, 30.0] {
            let k = Kernel::new(sigma);
            let var: f64 = k.boxes.iter().map(|&h| (h * (h + 1)) as f64 / 3.0).sum();
            assert!(
                (var.sqrt() - sigma).abs() < 0.25 * sigma,
                "{sigma}: {:?}",
                k.boxes
            );
            let total: f64 = k.boxes.iter().map(|&h| (2 * h + 1) as f64).product();
            let sum = k.weights[0] + 2.0 * k.weights[1..].iter().sum::<f64>();
            assert_eq!(sum, total);
        }
        // Inside a run the running sums give the kernel's weighted mean.
        let k = Kernel::new(4.8);
        let h = k.half;
        let n = 4 * h + 1;
        let src: Vec<f32> = (0..n).map(|i| ((i * 37) % 11) as f32).collect();
        let mut row = vec![0f32; 1];
        k.smooth_inside(&src, 0, 1, 2 * h, &mut row, &mut [Vec::new(), Vec::new()]);
        let direct: f64 = (0..n)
            .filter(|&j| j.abs_diff(2 * h) <= h)
            .map(|j| k.weights[j.abs_diff(2 * h)] * src[j] as f64)
            .sum::<f64>()
            / (k.weights[0] + 2.0 * k.weights[1..].iter().sum::<f64>());
        assert!((row[0] as f64 - direct).abs() < 1e-4, "{} {direct}", row[0]);
    }

    #[test]
    fn the_one_pass_box_sums_are_three_running_sums_bit_for_bit() {
        let mut seed = 5u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1 << 24) as f32
        };
        for (f, boxes, rows) in [
            (1, [1, 1, 2], 3),
            (123, [5, 5, 6], 512),
            (24, [0, 1, 1], 40),
        ] {
            let h: usize = boxes.iter().sum();
            let input: Vec<f32> = (0..(rows + 2 * h) * f)
                .map(|_| 2000.0 * next() - 1000.0)
                .collect();
            let (mut a, mut b) = (Vec::new(), Vec::new());
            running_sum(&input, f, boxes[0], &mut a);
            running_sum(&a, f, boxes[1], &mut b);
            running_sum(&b, f, boxes[2], &mut a);
            let want: Vec<u32> = a.iter().map(|v| (v * 0.37).to_bits()).collect();
            let mut got = vec![0f32; rows * f];
            box_sums(
                &input,
                f,
                boxes,
                0.37,
                &mut got,
                &mut [Vec::new(), Vec::new()],
            );
            let got: Vec<u32> = got.iter().map(|v| v.to_bits()).collect();
            assert_eq!(got, want, "{f} {boxes:?}");
        }
    }

    #[test]
    fn a_straight_trajectory_is_kept_to_the_ends_of_its_run() {
        let n = 300;
        let src: Vec<f32> = (0..n)
            .flat_map(|t| {
                let t = t as f32;
                [1.0 + 2.0 * t, 5.0 - 3.0 * t, 7.0]
            })
            .collect();
        let runs = runs(&vec![Some(0); n], |_| false);
        let out = smoothed(&src, 3, &runs, 9.6);
        for (i, (a, b)) in out.iter().zip(&src).enumerate() {
            assert!(
                (a - b).abs() < 0.01,
                "frame {} column {}: {a} against {b}",
                i / 3,
                i % 3
            );
        }
    }

    #[test]
    fn alternating_jitter_is_averaged_out_and_the_motion_kept() {
        let n = 2400;
        let clean: Vec<f32> = (0..n)
            .map(|t| 200.0 * (std::f32::consts::TAU * t as f32 / 1200.0).sin())
            .collect();
        let jittery: Vec<f32> = clean
            .iter()
            .enumerate()
            .map(|(t, &v)| v + if t % 2 == 0 { 10.0 } else { -10.0 })
            .collect();
        let runs = runs(&vec![Some(0); n], |_| false);
        let out = smoothed(&jittery, 1, &runs, 9.6);
        let rms = |x: &[f32]| {
            (x.iter()
                .zip(&clean)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f32>()
                / n as f32)
                .sqrt()
        };
        assert!((rms(&jittery) - 10.0).abs() < 1e-3);
        assert!(rms(&out) < 1.0, "{}", rms(&out));
    }

    #[test]
    fn runs_break_at_frames_not_estimated_and_at_jumps() {
        let l = Some(0);
        let leaves = [l, l, None, l, l, l];
        assert_eq!(
            runs(&leaves, |t| t == 4),
            [(0, 2), (0, 2), (0, 0), (3, 4), (4, 6), (4, 6)]
        );
        // Nothing is smoothed across the break: a still first part and a moving second part
        // stay as they are.
        let n = 100;
        let src: Vec<f32> = (0..n)
            .map(|t| if t < 50 { 0.0 } else { 1000.0 + 5.0 * t as f32 })
            .collect();
        for (leaves, jump) in [
            (
                (0..n).map(|t| (t != 50).then_some(0)).collect::<Vec<_>>(),
                n,
            ),
            (vec![Some(0); n], 50),
        ] {
            let runs = runs(&leaves, |t| t == jump);
            let out = smoothed(&src, 1, &runs, 4.8);
            for (t, (a, b)) in out.iter().zip(&src).enumerate() {
                assert!((a - b).abs() < 0.01, "frame {t}: {a} against {b}");
            }
        }
    }

    #[test]
    fn same_leaf_stretches_end_at_leaf_changes_and_runs() {
        let leaves = [Some(1), Some(1), Some(2), Some(2), None, Some(2)];
        let runs = runs(&leaves, |_| false);
        assert_eq!(
            same_leaf(&leaves, &runs),
            [(0, 2), (0, 2), (2, 4), (2, 4), (4, 5), (5, 6)]
        );
    }

    /// A model of three synthetic performers and a take of a fourth.
    fn unseen() -> (Model, NormalisedTake) {
        let train: Vec<Take> = (0..3)
            .map(|i| take(&format!("1{i}_01"), 600, [0.0; 3], i as f32))
            .collect();
        let labels = model::default_marker_set(&train);
        let set = TrainingSet::build(&train, &labels).unwrap();
        // Fine leaves with their own maps, so that the leaf changes often.
        let mut cfg = TrainConfig::default();
        cfg.tree.tolerance_mm = 1.0;
        cfg.tree.dim = 2;
        cfg.shrinkage = model::Shrinkage::Fixed(10.0);
        let (m, _) = model::train(&set, &cfg, &NoProgress).unwrap();
        let other = m
            .normalise_take(&take("20_01", 600, [0.0, 25.0, 15.0], 7.0))
            .unwrap();
        (m, other)
    }

    #[test]
    fn over_time_changes_only_frames_near_a_leaf_switch_and_never_a_single_map() {
        let (m, t) = unseen();
        let f = m.features();
        let global = Predictor::global(&m, None::<&dyn Correction>);
        let time = Options::from(BoneLengths::Off).with_time(Smoothing::Time);
        let alone = Options::from(BoneLengths::Off);
        let g = [time, alone].map(|o| estimate_take(&m, &t, &global, o, None, false));
        assert_eq!(
            g[0].poses, g[1].poses,
            "one map has no leaf switch to smooth"
        );
        let e = [time, alone].map(|o| from_principal_opts(&m, &t, None::<&dyn Correction>, o));
        let leaves = &e[0].leaves;
        let switches = leaves.windows(2).filter(|w| w[0] != w[1]).count();
        assert!(switches > 10, "{switches} leaf switches");
        // Principal markers as measured; frames far from a switch as each frame alone.
        let h = Kernel::new(SMOOTHING_SECONDS * t.fps).half;
        for fr in 0..t.frames() {
            let (a, b) = (&e[0].poses[fr * f..][..f], &e[1].poses[fr * f..][..f]);
            for &c in &m.tree.principal_features {
                assert_eq!(a[c], t.pose(fr)[c]);
            }
            let around = fr.saturating_sub(h)..(fr + h + 1).min(t.frames());
            if around.clone().all(|j| leaves[j] == leaves[fr]) {
                assert_eq!(a, b, "frame {fr}");
            }
        }
        // Smoother where the leaf changes, and no further from the truth.
        let others: Vec<usize> = (0..f)
            .filter(|c| !m.tree.principal_features.contains(c))
            .collect();
        let jerk = |e: &Estimated| -> f64 {
            (1..t.frames() - 1)
                .flat_map(|fr| others.iter().map(move |&c| (fr, c)))
                .map(|(fr, c)| {
                    let p = |k: usize| e.poses[k * f + c] as f64;
                    (p(fr + 1) - 2.0 * p(fr) + p(fr - 1)).powi(2)
                })
                .sum()
        };
        let rms = |e: &Estimated| -> f64 {
            let sse: f64 = (0..t.frames())
                .flat_map(|fr| others.iter().map(move |&c| (fr, c)))
                .map(|(fr, c)| (e.poses[fr * f + c] as f64 - t.pose(fr)[c] as f64).powi(2))
                .sum();
            (sse / (t.frames() * others.len()) as f64).sqrt()
        };
        // (Here 52 against 9,321 mm², and 18.96 against 18.98 mm.)
        assert!(
            jerk(&e[0]) < 0.1 * jerk(&e[1]),
            "{} {}",
            jerk(&e[0]),
            jerk(&e[1])
        );
        assert!(
            rms(&e[0]) < rms(&e[1]) + 0.01,
            "{} {}",
            rms(&e[0]),
            rms(&e[1])
        );
    }

    /// A performer's correction for the tests: an offset and a slope on the principal features.
    struct Affine {
        offset: Vec<f32>,
        slope: Vec<f32>,
    }

    impl Correction for Affine {
        fn correct(&self, s: &[f32], out: &mut [f32]) {
            let d = s.len();
            for (c, o) in out.iter_mut().enumerate() {
                let row = &self.slope[c * d..(c + 1) * d];
                *o += self.offset[c] + row.iter().zip(s).map(|(w, x)| w * x).sum::<f32>();
            }
        }

        fn bone_lengths(&self, _: &Model) -> Option<&[f32]> {
            None
        }
    }

    /// `estimate_take` as first written: each frame's map, then the reference over time, then
    /// each bone's median by a full selection and each frame held by `Rigid::project`.
    fn reference_estimate<C: Correction + ?Sized>(
        m: &Model,
        t: &NormalisedTake,
        predict: &Predictor<C>,
        opts: Options,
        keep_measured: bool,
    ) -> Estimated {
        let (f, n) = (m.features(), t.frames());
        let pf = &m.tree.principal_features;
        let mut poses = vec![0f32; n * f];
        let mut leaves = vec![None; n];
        let mut s = Vec::new();
        for fr in 0..n {
            if m.classifiable(t, fr) {
                m.principal_of(t.pose(fr), &mut s);
                let out = &mut poses[fr * f..(fr + 1) * f];
                leaves[fr] = Some(predict.predict(&s, None, out));
                for (&c, &v) in pf.iter().zip(&s) {
                    out[c] = v;
                }
            }
        }
        if opts.time == Smoothing::Time {
            over_time_reference(m, t, predict, &mut poses, &leaves);
        }
        let mut lengths = None;
        if opts.lengths == BoneLengths::Take && !m.rigid.is_empty() {
            let estimated: Vec<usize> = (0..n).filter(|&fr| leaves[fr].is_some()).collect();
            let target: Vec<f32> = m
                .rigid
                .bones
                .iter()
                .map(|b| {
                    let (a, b) = (3 * b.a as usize, 3 * b.b as usize);
                    let mut l: Vec<f32> = estimated
                        .iter()
                        .map(|&fr| {
                            let p = &poses[fr * f..(fr + 1) * f];
                            let d = |k: usize| p[b + k] - p[a + k];
                            (d(0) * d(0) + d(1) * d(1) + d(2) * d(2)).sqrt()
                        })
                        .collect();
                    let mid = l.len() / 2;
                    *l.select_nth_unstable_by(mid, f32::total_cmp).1
                })
                .collect();
            let held = m.rigid.held(&m.principal_markers, m.labels.len());
            for &fr in &estimated {
                let pose = &mut poses[fr * f..(fr + 1) * f];
                let mut mine = held.clone();
                if keep_measured {
                    let miss = t.frame_missing(fr);
                    for p in 0..m.labels.len() {
                        mine[p] = held[p] || !miss[p];
                        if !miss[p] {
                            pose[3 * p..3 * p + 3].copy_from_slice(&t.pose(fr)[3 * p..3 * p + 3]);
                        }
                    }
                }
                m.rigid.project(pose, &mine, &target);
            }
            lengths = Some(target);
        }
        Estimated {
            poses,
            leaves,
            lengths,
        }
    }

    #[test]
    fn on_real_frames_the_fast_estimate_is_the_reference_within_a_hundredth_of_a_millimetre() {
        // The bundled CMU C3D sample: a model of two performers (02, 85), the takes of a third
        // (07) it never saw, estimated as served and held each frame alone, the measured
        // markers kept or not.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
        let load = |name: &str| crate::formats::load(&dir.join(name)).unwrap();
        let train = [load("02_01.c3d"), load("85_02.c3d")];
        let labels = model::default_marker_set(&train);
        let set = TrainingSet::build(&train, &labels).unwrap();
        let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress).unwrap();
        assert!(m.rigid.bones.len() >= 10, "{} bones", m.rigid.bones.len());
        let predict = Predictor::leaves(&m, None::<&dyn Correction>);
        let served = Options::default();
        for name in ["07_01.c3d", "07_12.c3d"] {
            let t = m.normalise_take(&load(name)).unwrap();
            for (opts, keep) in [
                (served, false),
                (served, true),
                (served.with_time(Smoothing::Off), false),
            ] {
                let fast = estimate_take(&m, &t, &predict, opts, None, keep);
                let slow = reference_estimate(&m, &t, &predict, opts, keep);
                assert_eq!(fast.leaves, slow.leaves, "{name}");
                assert!(fast.leaves.iter().filter(|l| l.is_some()).count() > 200);
                let worst = fast
                    .poses
                    .iter()
                    .zip(&slow.poses)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(worst <= 0.01, "{name} {opts:?} {keep}: {worst} mm");
                let (a, b) = (fast.lengths.unwrap(), slow.lengths.unwrap());
                for (x, y) in a.iter().zip(&b) {
                    assert!((x - y).abs() <= 0.01, "{name}: {x} against {y}");
                }
            }
        }
    }

    #[test]
    fn the_fast_estimate_is_the_reference_within_a_hundredth_of_a_millimetre() {
        let (mut m, _) = unseen();
        // Bones between every pair of neighbouring markers (some between two principal ones,
        // which stay as they are), lengths the take's own.
        let markers = m.labels.len() as u32;
        m.rigid = rigid::Rigid {
            bones: (0..markers - 1)
                .map(|a| rigid::Bone {
                    a,
                    b: a + 1,
                    mean_mm: 300.0,
                    spread: 0.0,
                })
                .collect(),
            still: vec![],
        };
        // A long take (several chunks), with frames that cannot be estimated, a jump, and
        // markers the request did not measure (for `keep_measured`).
        let mut t = m
            .normalise_take(&take("20_01", 2300, [0.0, 25.0, 15.0], 7.0))
            .unwrap();
        let (mk, f) = (m.labels.len(), m.features());
        let principal = m.principal_markers[0];
        for fr in [0, 700, 701, 1500] {
            t.missing[fr * mk + principal] = true;
            t.poses[fr * f + 3 * principal..fr * f + 3 * principal + 3].fill(0.0);
        }
        for fr in 1100..2300 {
            t.poses[fr * f + 3 * principal] += 400.0;
        }
        for fr in 0..t.frames() {
            for p in (0..mk).filter(|p| !m.principal_markers.contains(p)) {
                if (fr / 37 + p) % 3 != 0 {
                    t.missing[fr * mk + p] = true;
                }
            }
        }
        let d = m.tree.principal_features.len();
        let affine = Affine {
            offset: (0..f).map(|c| (c % 7) as f32 - 3.0).collect(),
            slope: (0..f * d).map(|i| ((i % 11) as f32 - 5.0) * 0.01).collect(),
        };
        let served = Options::default();
        let variants = [
            served,
            served.with_time(Smoothing::Off),
            Options::from(BoneLengths::Off),
            Options::from(BoneLengths::Off).with_time(Smoothing::Time),
        ];
        let check = |label: &str, fast: &Estimated, slow: &Estimated, exact: bool| {
            assert_eq!(fast.leaves, slow.leaves, "{label}");
            assert!(fast.leaves.iter().filter(|l| l.is_none()).count() >= 4);
            let worst = fast
                .poses
                .iter()
                .zip(&slow.poses)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(worst <= 0.01, "{label}: {worst} mm");
            if exact {
                assert_eq!(fast.poses, slow.poses, "{label}");
            }
            match (&fast.lengths, &slow.lengths) {
                (Some(a), Some(b)) => {
                    for (x, y) in a.iter().zip(b) {
                        assert!((x - y).abs() <= 0.01, "{label}: {x} against {y}");
                    }
                }
                (a, b) => assert_eq!(a.is_some(), b.is_some(), "{label}"),
            }
        };
        for (name, predict) in [
            ("leaves", Predictor::leaves(&m, None::<&dyn Correction>)),
            (
                "corrected",
                Predictor::leaves(&m, Some(&affine as &dyn Correction)),
            ),
            ("global", Predictor::global(&m, None::<&dyn Correction>)),
        ] {
            for opts in variants {
                for keep in [false, true] {
                    let fast = estimate_take(&m, &t, &predict, opts, None, keep);
                    let slow = reference_estimate(&m, &t, &predict, opts, keep);
                    // Each frame alone is the same arithmetic: the same bits.
                    let exact = opts.time == Smoothing::Off;
                    check(&format!("{name} {opts:?} {keep}"), &fast, &slow, exact);
                }
            }
        }
    }
}
