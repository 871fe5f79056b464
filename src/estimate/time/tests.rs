use super::super::{from_principal_opts, BoneLengths, Correction, Estimated, Options, Smoothing};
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

/// A bundled take of the CMU C3D sample.
fn sample_take(name: &str) -> Take {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
    crate::formats::load(&dir.join(name)).unwrap()
}

/// A model of two performers (02, 85) of the bundled CMU C3D sample, trained once.
fn sample_model() -> &'static Model {
    static MODEL: std::sync::OnceLock<Model> = std::sync::OnceLock::new();
    MODEL.get_or_init(|| {
        let train = [sample_take("02_01.c3d"), sample_take("85_02.c3d")];
        let labels = model::default_marker_set(&train);
        let set = TrainingSet::build(&train, &labels).unwrap();
        model::train(&set, &TrainConfig::default(), &NoProgress)
            .unwrap()
            .0
    })
}

/// [`crate::estimate::complete_with`] as it was written before it answered in place (a pose
/// per frame, taken to the world whole, then copied): the reference the in-place one is held
/// to, bit for bit.
fn reference_complete(m: &Model, take: &Take) -> crate::estimate::Completed {
    use crate::estimate::{best_subspace_fit, calibrated, Method};
    let norm = m.normalise_take(take).unwrap();
    let est = calibrated(
        m,
        &norm,
        None::<&dyn Correction>,
        BoneLengths::Take.into(),
        true,
    );
    let (mm, f, d) = (m.labels.len(), m.features(), m.tree.dim);
    let mut out = take.select(&m.labels).unwrap();
    let (mut leaves, mut methods) = (Vec::new(), Vec::new());
    for fr in 0..norm.frames() {
        let miss = norm.frame_missing(fr);
        let (method, leaf, pose) = if !miss.iter().any(|&x| x) {
            (Method::Measured, est.leaves[fr], None)
        } else if !norm.root_ok[fr] {
            (Method::Undecided, None, None)
        } else if let Some(leaf) = est.leaves[fr] {
            let pose = est.poses[fr * f..(fr + 1) * f].to_vec();
            (Method::PrincipalMap, Some(leaf), Some(pose))
        } else if miss.iter().filter(|&&x| !x).count() * 3 < d + 3 {
            (Method::Undecided, None, None)
        } else {
            let (leaf, pose) = best_subspace_fit(m, norm.pose(fr), miss);
            (Method::SubspaceFit, Some(leaf), Some(pose))
        };
        if let Some(mut pose) = pose {
            norm.roots[fr].to_world(&mut pose);
            for p in 0..mm {
                if out.missing[fr * mm + p] {
                    out.positions_mm[fr * f + 3 * p..fr * f + 3 * p + 3]
                        .copy_from_slice(&pose[3 * p..3 * p + 3]);
                    out.missing[fr * mm + p] = false;
                }
            }
        }
        leaves.push(leaf);
        methods.push(method);
    }
    crate::estimate::Completed {
        take: out,
        leaves,
        methods,
    }
}

/// `take` in the model's order with only the principal and root markers given (the others
/// NaN and missing): what a request for estimation from principal markers sends.
fn principal_only(m: &Model, take: &Take) -> Take {
    let mut t = take.select(&m.labels).unwrap();
    let roots = m.root.points();
    let mm = m.labels.len();
    for fr in 0..t.frames() {
        for p in (0..mm).filter(|p| !m.principal_markers.contains(p) && !roots.contains(p)) {
            t.missing[fr * mm + p] = true;
            t.positions_mm[(fr * mm + p) * 3..(fr * mm + p) * 3 + 3].fill(f32::NAN);
        }
    }
    t
}

#[test]
fn completing_in_place_is_the_frame_by_frame_completion() {
    let m = sample_model();
    let bits = |t: &Take| {
        t.positions_mm
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
    };
    let given = principal_only(m, &sample_take("07_01.c3d"));
    // Some frames lack a principal marker (a subspace fit or undecided), some the root.
    let mut gappy = given.clone();
    let mm = m.labels.len();
    let (pm, root) = (m.principal_markers[0], m.root.points()[0]);
    for fr in (40..60).chain(200..203) {
        gappy.missing[fr * mm + if fr < 100 { pm } else { root }] = true;
    }
    for t in [&given, &gappy] {
        let fast = crate::estimate::complete_with(m, t, None::<&dyn Correction>, BoneLengths::Take)
            .unwrap();
        let slow = reference_complete(m, t);
        assert_eq!(bits(&fast.take), bits(&slow.take));
        assert_eq!(fast.take.missing, slow.take.missing);
        assert_eq!((&fast.leaves, &fast.methods), (&slow.leaves, &slow.methods));
    }
}

#[test]
fn on_real_frames_the_fast_estimate_is_the_reference_within_a_hundredth_of_a_millimetre() {
    // The bundled CMU C3D sample: a model of two performers (02, 85), the takes of a third
    // (07) it never saw, estimated as served and held each frame alone, the measured
    // markers kept or not.
    let load = sample_take;
    let m = sample_model();
    assert!(m.rigid.bones.len() >= 10, "{} bones", m.rigid.bones.len());
    let predict = Predictor::leaves(m, None::<&dyn Correction>);
    let served = Options::default();
    for name in ["07_01.c3d", "07_12.c3d"] {
        let t = m.normalise_take(&load(name)).unwrap();
        // The lengths measured inside the pass over time are its answer's, bit for bit,
        // whatever the chunks.
        let f = m.features();
        let (mut poses, mut lv, mut parts) = (
            vec![0f32; t.frames() * f],
            vec![None; t.frames()],
            Vec::new(),
        );
        assert!(estimate(
            m,
            &t,
            &predict,
            &mut poses,
            &mut lv,
            Some((&m.rigid, &mut parts))
        ));
        let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(m.rigid.medians_of_parts(&parts)),
            bits(
                m.rigid
                    .take_lengths_of(&poses, f, 97, |fr| lv[fr].is_some())
            )
        );
        for (opts, keep) in [
            (served, false),
            (served, true),
            (served.with_time(Smoothing::Off), false),
        ] {
            let fast = estimate_take(m, &t, &predict, opts, None, keep);
            let slow = reference_estimate(m, &t, &predict, opts, keep);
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
                // Each frame alone and not held is the same arithmetic: the same bits (held,
                // the lanes' reciprocal square root is within 1e-3 mm of `project`).
                let exact = opts.time == Smoothing::Off && opts.lengths == BoneLengths::Off;
                check(&format!("{name} {opts:?} {keep}"), &fast, &slow, exact);
            }
        }
    }
}
