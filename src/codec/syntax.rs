//! The frame syntax shared by encoder and decoder: the stream's [`Params`], every adaptive
//! context ([`Contexts`]), what the decoder remembers between frames ([`State`]), the prediction
//! of a normalised frame ([`predict_model`]: carry or reset), and the mask and correction
//! elements. The encoder runs exactly this code, so what it measures is what the decoder makes.

use super::entropy::{Bit, IntCtx, Sink, Source};
use super::error::CodecError;
use super::geometry::Geometry;
use super::root::Root;

/// Sections, in stream order.
pub(super) const SECTIONS: usize = 6;
pub(super) const S_MASK: usize = 0;
pub(super) const S_ROOT: usize = 1;
pub(super) const S_LEAF: usize = 2;
pub(super) const S_COEF: usize = 3;
pub(super) const S_RESID: usize = 4;
pub(super) const S_RAW: usize = 5;

/// The sink of section `section`: its own when every section has one, else the one shared.
#[inline]
pub(super) fn sink<S: Sink>(sinks: &mut [S], section: usize) -> &mut S {
    let i = if sinks.len() == 1 { 0 } else { section };
    let s = &mut sinks[i];
    s.section(section);
    s
}

/// The source of section `section` (see [`sink`]).
#[inline]
pub(super) fn source<S: Source>(sources: &mut [S], section: usize) -> &mut S {
    let i = if sources.len() == 1 { 0 } else { section };
    &mut sources[i]
}

/// Stream parameters (all in the payload preamble).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Params {
    /// Format version the stream is written in (1: no key frames, one coder per section).
    pub version: u32,
    /// Frames per block: every block starts from a fresh state (a key frame).
    pub key_interval: usize,
    pub tolerance: f64,
    pub s_c: f64,
    pub s_o: f64,
    pub s_h: f64,
    pub s_r: f64,
    pub s_w: f64,
    pub s_e: f64,
    /// Drift gain, decay per frame, and lag (frames added to `Δt`).
    pub beta: f64,
    pub gamma: f64,
    pub lag: f64,
    pub coef_order: u8,
    pub root_order: u8,
    pub extra_order: u8,
    /// Encoder only: extra vectors used and the correction target (fraction of the budget).
    pub extra_k: usize,
    pub hysteresis: f64,
}

/// Format 3's preamble flags: fps and ε as f32 (exact), the drift parameters at their defaults
/// ([`DEFAULT_DRIFT`]) and not stored, the three prediction orders packed in one byte.
pub(super) const PRE_FPS_F32: u8 = 1;
pub(super) const PRE_TOL_F32: u8 = 2;
pub(super) const PRE_DRIFT_DEFAULT: u8 = 4;
pub(super) const PRE_ORDERS_PACKED: u8 = 8;

/// Drift gain, decay per frame and lag a format 3 stream leaves out when it uses them (the
/// encoder's defaults since format 3: tuned on held-out Bandai, CMU C3D and BVH takes,
/// BENCHMARKS.md "Compression with time, second pass"). Part of the format: never change them
/// without a new version.
pub(super) const FORMAT3_DRIFT: [f64; 3] = [0.7, 0.75, 0.0];

/// [`FORMAT3_DRIFT`] as stored (f32).
pub(super) fn default_drift() -> [f64; 3] {
    FORMAT3_DRIFT.map(super::encoder::f32_down)
}

/// Format 3's steps as multiples of ε: coefficient, origin, residual, extra (the heading's is
/// the origin's over 500 mm; the raw step depends on the take's coordinates). The encoder's
/// defaults; part of the format like [`FORMAT3_DRIFT`].
pub(super) const FORMAT3_STEPS_OF_TOL: [f64; 4] = [2.0, 0.2, 0.9, 1.0];

/// The steps (coefficient, origin, heading, residual, raw, extra) the encoder takes by default
/// at ε = `tol`, as stored; a format 3 preamble stores only those that differ (raw's depends on
/// the take's coordinates: never derived, NaN here).
pub(super) fn derived_steps(tol: f64) -> [f64; 6] {
    use super::encoder::f32_down;
    let [c, o, r, e] = FORMAT3_STEPS_OF_TOL;
    let s_o = f32_down(o * tol);
    [
        f32_down(c * tol),
        s_o,
        f32_down(s_o / 500.0),
        f32_down(r * tol),
        f64::NAN,
        f32_down(e * tol),
    ]
}

/// Buckets of "frames since the marker's last correction", the context of its flag.
const SINCE_BUCKETS: usize = 3;

fn since_bucket(since: u32) -> usize {
    match since {
        0 | 1 => 0,
        2..=4 => 1,
        _ => 2,
    }
}

/// Contexts of one kind of corrections. From format 2 on a correction's sign per axis is coded
/// in a context of its marker and axis and the sign of that marker's last correction on it (a
/// marker the carried pose lags behind is corrected the same way again).
pub(super) struct CorrCtx {
    pub any: [Bit; 2],
    pub marker: Vec<[Bit; SINCE_BUCKETS]>,
    pub ints: [IntCtx; 3],
    pub sign: Vec<[[Bit; 3]; 3]>,
    /// Per marker and axis: the sign of its last correction (format 2).
    pub last: Vec<[i8; 3]>,
}

impl CorrCtx {
    pub fn new(markers: usize) -> CorrCtx {
        CorrCtx {
            any: [Bit::default(); 2],
            marker: vec![[Bit::default(); SINCE_BUCKETS]; markers],
            ints: Default::default(),
            sign: vec![[[Bit::default(); 3]; 3]; markers],
            last: vec![[0; 3]; markers],
        }
    }
}

/// Every adaptive context of the frame syntax.
pub(super) struct Contexts {
    pub mask_same: Bit,
    pub mask_toggle: Vec<[Bit; 2]>,
    pub root: [IntCtx; 4],
    pub leaf_same: [Bit; 2],
    pub leaf_tree: Vec<Bit>,
    pub reset: [Bit; 2],
    pub coef: Vec<[IntCtx; 2]>,
    pub extra: Vec<IntCtx>,
    pub resid: CorrCtx,
    pub raw: CorrCtx,
}

impl Contexts {
    pub fn new(markers: usize, d: usize, k: usize, leaf_bits: u32) -> Contexts {
        Contexts {
            mask_same: Bit::default(),
            mask_toggle: vec![[Bit::default(); 2]; markers],
            root: Default::default(),
            leaf_same: [Bit::default(); 2],
            leaf_tree: vec![Bit::default(); 1 << leaf_bits],
            reset: [Bit::default(); 2],
            coef: vec![Default::default(); d],
            extra: vec![Default::default(); k],
            resid: CorrCtx::new(markers),
            raw: CorrCtx::new(markers),
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Prev {
    None,
    Model(u32),
    Raw,
}

/// What the decoder remembers between frames.
#[derive(Clone)]
pub(super) struct State {
    pub prev: Prev,
    /// The last decoded pose in the local frame of the last normalised frame.
    pub x_local: Vec<f64>,
    /// The last decoded pose in the world.
    pub x_world: Vec<f64>,
    pub q1: Vec<i64>,
    pub q2: Vec<i64>,
    /// Consecutive normalised frames in the current leaf, ending at the previous frame.
    pub coef_run: u32,
    /// The previous carry frame's extra integers (zero after any other frame).
    pub u1: Vec<i64>,
    pub r1: [i64; 4],
    pub r2: [i64; 4],
    /// Consecutive normalised frames ending at the previous one; `r1` holds the last root seen
    /// once `root_seen`.
    pub root_run: u32,
    pub root_seen: bool,
    pub mask: Vec<bool>,
    pub any_corrected: bool,
    /// Per coordinate: drift of the carried pose per frame (local frame).
    pub vel: Vec<f64>,
    /// Per marker: frames since its last correction (capped).
    pub since: Vec<u32>,
}

impl State {
    pub fn new(markers: usize, d: usize, k: usize) -> State {
        State {
            prev: Prev::None,
            x_local: vec![0.0; 3 * markers],
            x_world: vec![0.0; 3 * markers],
            q1: vec![0; d],
            q2: vec![0; d],
            coef_run: 0,
            u1: vec![0; k],
            r1: [0; 4],
            r2: [0; 4],
            root_run: 0,
            root_seen: false,
            mask: vec![false; markers],
            any_corrected: false,
            vel: vec![0.0; 3 * markers],
            since: vec![1; markers],
        }
    }

    pub fn root_prediction(&self, order: u8) -> [i64; 4] {
        let mut p = [0i64; 4];
        if self.root_seen {
            for (ch, v) in p.iter_mut().enumerate() {
                *v = if order >= 2 && self.root_run >= 2 {
                    self.r1[ch].saturating_mul(2).saturating_sub(self.r2[ch])
                } else {
                    self.r1[ch]
                };
            }
        }
        p
    }
}

/// The decoder's prediction for a normalised frame (shared by the encoder): carry or reset.
pub(super) struct Frame<'a> {
    pub leaf: u32,
    pub reset: bool,
    pub q: &'a [i64],
    pub ref_q: &'a [i64],
    pub u: &'a [i64],
}

pub(super) fn predict_model(
    g: &Geometry,
    st: &State,
    p: &Params,
    fr: &Frame,
    prev_local: &[f64],
    out: &mut [f64],
) {
    let (mean, basis) = g.leaf(fr.leaf);
    // The coefficient and extra steps computed where they are added (the same values as
    // collected into vectors first, without two allocations a frame).
    if fr.reset {
        for (o, &m) in out.iter_mut().zip(mean) {
            *o = m as f64;
        }
        add_rows_of(basis, fr.q.len(), |k| fr.q[k] as f64 * p.s_c, out);
    } else {
        for ((o, &x), &v) in out.iter_mut().zip(prev_local).zip(&st.vel) {
            *o = x + v;
        }
        add_rows_of(
            basis,
            fr.q.len(),
            |k| (fr.q[k] - fr.ref_q[k]) as f64 * p.s_c,
            out,
        );
        if g.k > 0 {
            add_rows_of(&g.extra, fr.u.len(), |k| fr.u[k] as f64 * p.s_e, out);
        }
    }
}

/// Coefficient prediction `pred` and carry reference `ref_q` for a frame in `leaf`;
/// `prev_local` is the previous decoded pose in this frame's local coordinates.
pub(super) fn coef_prediction(
    g: &Geometry,
    st: &State,
    p: &Params,
    leaf: u32,
    prev_local: &[f64],
    pred: &mut [i64],
    ref_q: &mut [i64],
) {
    match st.prev {
        Prev::Model(l) if l == leaf => {
            for k in 0..g.d {
                ref_q[k] = st.q1[k];
                pred[k] = if p.coef_order >= 2 && st.coef_run >= 2 {
                    st.q1[k].saturating_mul(2).saturating_sub(st.q2[k])
                } else {
                    st.q1[k]
                };
            }
        }
        Prev::None => {
            pred.fill(0);
            ref_q.fill(0);
        }
        _ => {
            g.project_ints(leaf, prev_local, p.s_c, pred);
            ref_q.copy_from_slice(pred);
        }
    }
}

pub(super) fn extra_prediction(st: &State, p: &Params, out: &mut [i64]) {
    if p.extra_order >= 2 {
        out.copy_from_slice(&st.u1);
    } else {
        out.fill(0);
    }
}

/// The previous decoded pose in the local frame of a frame with root `root`.
pub(super) fn previous_local(st: &State, root: &Root, out: &mut [f64]) {
    match st.prev {
        Prev::Model(_) => out.copy_from_slice(&st.x_local),
        Prev::Raw => {
            for (o, w) in out.chunks_exact_mut(3).zip(st.x_world.chunks_exact(3)) {
                o.copy_from_slice(&root.local_of(w));
            }
        }
        Prev::None => out.fill(0.0),
    }
}

/// After a frame's corrections: the drift (zeroed by a reset, decayed, gains from the
/// corrections) and the frames since each marker's last correction.
pub(super) fn after_corrections(
    st: &mut State,
    p: &Params,
    reset: bool,
    corr: &Corrections,
    step: f64,
    model: bool,
) {
    if model {
        if reset {
            st.vel.fill(0.0);
        } else if p.gamma != 1.0 {
            st.vel.iter_mut().for_each(|v| *v *= p.gamma);
        }
        for (j, v) in corr {
            let k = p.beta / (st.since[*j] as f64 + p.lag);
            for a in 0..3 {
                st.vel[3 * j + a] += k * v[a] as f64 * step;
            }
        }
    }
    for s in st.since.iter_mut() {
        *s = (*s + 1).min(1000);
    }
    for (j, _) in corr {
        st.since[*j] = 1;
    }
}

pub(super) fn commit_model(st: &mut State, fr: &Frame, root_q: [i64; 4], root: &Root, x: &[f64]) {
    let same = st.prev == Prev::Model(fr.leaf);
    st.coef_run = if same { st.coef_run + 1 } else { 1 };
    st.q2.copy_from_slice(&st.q1);
    st.q1.copy_from_slice(fr.q);
    if fr.reset {
        st.u1.fill(0);
    } else {
        st.u1.copy_from_slice(fr.u);
    }
    st.r2 = st.r1;
    st.r1 = root_q;
    st.root_run += 1;
    st.root_seen = true;
    st.x_local.copy_from_slice(x);
    for (w, v) in st.x_world.chunks_exact_mut(3).zip(x.chunks_exact(3)) {
        w.copy_from_slice(&root.world_of(v));
    }
    st.prev = Prev::Model(fr.leaf);
}

pub(super) fn commit_raw(st: &mut State, x: &[f64]) {
    st.x_world.copy_from_slice(x);
    st.prev = Prev::Raw;
    st.coef_run = 0;
    st.root_run = 0;
    st.u1.fill(0);
}

/// World output of one marker, as the decoder writes it.
#[inline]
pub(super) fn emit(root: Option<&Root>, v: &[f64]) -> [f32; 3] {
    match root {
        Some(r) => {
            let w = r.world_of(v);
            [w[0] as f32, w[1] as f32, w[2] as f32]
        }
        None => [v[0] as f32, v[1] as f32, v[2] as f32],
    }
}

/// Marker corrections: `(marker, integers)`, sorted by marker.
pub(super) type Corrections = Vec<(usize, [i64; 3])>;

pub(super) fn write_mask<S: Sink>(s: &mut S, cx: &mut Contexts, st: &mut State, missing: &[bool]) {
    let same = st.mask.as_slice() == missing;
    s.bit(&mut cx.mask_same, !same);
    if !same {
        for (j, (&was, &now)) in st.mask.iter().zip(missing).enumerate() {
            s.bit(&mut cx.mask_toggle[j][was as usize], was != now);
        }
        st.mask.copy_from_slice(missing);
    }
}

pub(super) fn read_mask<S: Source>(
    s: &mut S,
    cx: &mut Contexts,
    st: &mut State,
) -> Result<(), CodecError> {
    if s.bit(&mut cx.mask_same)? {
        for (m, ctx) in st.mask.iter_mut().zip(cx.mask_toggle.iter_mut()) {
            if s.bit(&mut ctx[*m as usize])? {
                *m = !*m;
            }
        }
    }
    Ok(())
}

pub(super) fn write_corrections<S: Sink>(
    s: &mut S,
    cx: &mut CorrCtx,
    st: &mut State,
    corr: &Corrections,
    version: u32,
) {
    s.bit(&mut cx.any[st.any_corrected as usize], !corr.is_empty());
    st.any_corrected = !corr.is_empty();
    if corr.is_empty() {
        return;
    }
    let mut it = corr.iter().peekable();
    for (j, &miss) in st.mask.iter().enumerate() {
        if miss {
            continue;
        }
        let b = since_bucket(st.since[j]);
        let on = it.peek().is_some_and(|c| c.0 == j);
        s.bit(&mut cx.marker[j][b], on);
        if on {
            let (_, v) = it.next().expect("peeked");
            for a in 0..3 {
                if version == 1 {
                    s.int(&mut cx.ints[a], v[a]);
                } else {
                    let last = (cx.last[j][a] + 1) as usize;
                    s.int_sign(&mut cx.ints[a], &mut cx.sign[j][a][last], v[a]);
                    cx.last[j][a] = v[a].signum() as i8;
                }
            }
        }
    }
    debug_assert!(it.peek().is_none());
}

pub(super) fn read_corrections<S: Source>(
    s: &mut S,
    cx: &mut CorrCtx,
    st: &mut State,
    corr: &mut Corrections,
    version: u32,
) -> Result<(), CodecError> {
    corr.clear();
    st.any_corrected = s.bit(&mut cx.any[st.any_corrected as usize])?;
    if !st.any_corrected {
        return Ok(());
    }
    for (j, &miss) in st.mask.iter().enumerate() {
        if miss {
            continue;
        }
        let b = since_bucket(st.since[j]);
        if s.bit(&mut cx.marker[j][b])? {
            let mut v = [0i64; 3];
            for a in 0..3 {
                v[a] = if version == 1 {
                    s.int(&mut cx.ints[a])?
                } else {
                    let last = (cx.last[j][a] + 1) as usize;
                    let val = s.int_sign(&mut cx.ints[a], &mut cx.sign[j][a][last])?;
                    cx.last[j][a] = val.signum() as i8;
                    val
                };
            }
            corr.push((j, v));
        }
    }
    Ok(())
}

pub(super) fn apply_corrections(corr: &Corrections, step: f64, x: &mut [f64]) {
    for (j, v) in corr {
        for (xa, &va) in x[3 * j..3 * j + 3].iter_mut().zip(v) {
            *xa += va as f64 * step;
        }
    }
}

/// `out += Σ_k c_k row_k` over `rows` (`c.len() × f`).
pub(super) fn add_rows<T: Copy + Into<f64>>(rows: &[T], c: &[f64], out: &mut [f64]) {
    add_rows_of(rows, c.len(), |k| c[k], out)
}

/// [`add_rows`] with `c_k = c(k)` for `k < n`. Where the CPU has AVX2 the same loop is compiled
/// for it: four f64 lanes instead of SSE2's two, each a multiplication then an addition (no
/// fused multiply-add is formed from separate operations), so the same values.
#[inline(always)]
pub(super) fn add_rows_of<T: Copy + Into<f64>>(
    rows: &[T],
    n: usize,
    c: impl Fn(usize) -> f64,
    out: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { add_rows_avx2(rows, n, c, out) };
    }
    add_rows_body(rows, n, c, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn add_rows_avx2<T: Copy + Into<f64>>(
    rows: &[T],
    n: usize,
    c: impl Fn(usize) -> f64,
    out: &mut [f64],
) {
    add_rows_body(rows, n, c, out)
}

#[inline(always)]
fn add_rows_body<T: Copy + Into<f64>>(
    rows: &[T],
    n: usize,
    c: impl Fn(usize) -> f64,
    out: &mut [f64],
) {
    let f = out.len();
    for k in 0..n {
        let ck = c(k);
        if ck == 0.0 {
            continue;
        }
        for (o, &b) in out.iter_mut().zip(&rows[k * f..(k + 1) * f]) {
            *o += ck * b.into();
        }
    }
}
