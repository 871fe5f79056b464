//! [`super::Smoothing::Time`]: estimates from principal markers smoothed across the frames
//! where the tree's leaf changes, within runs of consecutive estimated frames.
//!
//! The principal function is [`estimate`]; [`Smoother`] is the local linear fit it uses, over a
//! bell-shaped [`Kernel`] whose sums cost three running sums per frame whatever its width.

use super::{Correction, Predictor, CHUNK, JUMP_MM_PER_S, MAX_SMOOTHING_FRAMES, SMOOTHING_SECONDS};
use crate::model::descent::Descent;
use crate::model::rigid::{LengthPart, Rigid};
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
        // Not cleared first (a memset of every row, 2-3% of a profile of the four estimates):
        // the running sums write every row inside a run, the rows near its ends are cleared
        // before their sums.
        sm.resize(frames.len() * f, 0.0);
        let mut t = c0;
        while t < frames.end {
            if !self.inside(t) {
                if want(t) {
                    let row = &mut sm[(t - c0) * f..(t - c0 + 1) * f];
                    row.fill(0.0);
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
///
/// `lengths`: the squared bone lengths of every estimated frame are measured too, each chunk's
/// while its answer is in cache ([`Rigid::chunk_lengths`], into `parts`: the take's lengths
/// are their medians), which saves the holding a pass over the take.
pub(super) fn estimate<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    predict: &Predictor<C>,
    poses: &mut [f32],
    leaves: &mut [Option<u32>],
    lengths: Option<(&Rigid, &mut Vec<LengthPart>)>,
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
            let mut descent = Descent::new(&model.tree);
            for (k, (row, leaf)) in rows.chunks_mut(p).zip(lv.iter_mut()).enumerate() {
                let fr = c * CHUNK + k;
                if model.classifiable(take, fr) {
                    let pose = take.pose(fr);
                    for (o, &col) in row.iter_mut().zip(pf) {
                        *o = pose[col];
                    }
                    *leaf = Some(predict.next_leaf(&mut descent, row));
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
    // Per chunk ([`chunk`]), in one parallel pass.
    let context = Context {
        predict,
        smoother: &smoother,
        same: &same,
        leaves,
        s: &s,
        pf,
        f,
        n,
    };
    let (rigid, parts) = lengths.unzip();
    let chunk_parts: Vec<LengthPart> = poses
        .par_chunks_mut(f * CHUNK)
        .enumerate()
        .map_init(
            || {
                let v = Vec::new;
                (v(), v(), v(), v(), [v(), v()])
            },
            |(e, near, sm, smoothed_s, scratch), (c, out)| {
                let scratch = ChunkScratch {
                    e,
                    near,
                    sm,
                    smoothed_s,
                    scratch,
                };
                chunk(&context, scratch, c, out);
                let c0 = c * CHUNK;
                rigid.map_or((Vec::new(), 0), |r| {
                    r.chunk_lengths(out, f, |i| leaves[c0 + i].is_some())
                })
            },
        )
        .collect();
    if let Some(parts) = parts {
        *parts = chunk_parts;
    }
    true
}

/// What every chunk of [`estimate`] reads.
struct Context<'a, C: Correction + ?Sized> {
    predict: &'a Predictor<'a, C>,
    smoother: &'a Smoother<'a>,
    same: &'a [(usize, usize)],
    leaves: &'a [Option<u32>],
    /// The principal features of every frame.
    s: &'a [f32],
    pf: &'a [usize],
    f: usize,
    n: usize,
}

/// The buffers a chunk of [`estimate`] reuses.
struct ChunkScratch<'a> {
    e: &'a mut Vec<f32>,
    near: &'a mut Vec<f32>,
    sm: &'a mut Vec<f32>,
    smoothed_s: &'a mut Vec<f32>,
    scratch: &'a mut [Vec<f32>; 2],
}

/// Chunk `c` of [`estimate`] into `out`: with the frames within the kernel's reach either side,
/// S(s) at the chunk's frames near a switch, e at every frame, e − T(S(s)) at those frames, then
/// S(e) plus that. Everything a chunk needs is its own (the few frames either side mapped
/// twice, by it and its neighbour, the same way), so no take-sized buffer beyond the answer.
fn chunk<C: Correction + ?Sized>(cx: &Context<C>, b: ChunkScratch, c: usize, out: &mut [f32]) {
    let Context {
        predict,
        smoother,
        same,
        leaves,
        s,
        pf,
        f,
        n,
    } = *cx;
    let ChunkScratch {
        e,
        near,
        sm,
        smoothed_s,
        scratch,
    } = b;
    let p = pf.len();
    let h = smoother.kernel.half;
    let switch = |t: usize| smoother.near_switch(t, same);
    let frames = c * CHUNK..c * CHUNK + out.len() / f;
    let reach = frames.start.saturating_sub(h)..(frames.end + h).min(n);
    let any = frames.clone().any(switch);
    let mapped = if any { reach.clone() } else { frames.clone() };
    // Every row of `e` is written below (a frame not estimated as zeros); `near` is
    // read only at the frames near a switch, which write it: neither is cleared first.
    e.resize(mapped.len() * f, 0.0);
    near.resize(if any { out.len() } else { 0 }, 0.0);
    if any {
        smoother.smooth(s, 0, p, frames.clone(), switch, smoothed_s, scratch);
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
mod tests;
