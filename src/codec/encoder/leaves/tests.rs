use super::bounds::{distance, error_lower_bound};
use super::*;

/// Values of varied sign and magnitude, reproducible, with every f32 rounding in play.
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (s >> 40) as f32 / (1u64 << 24) as f32;
            (u - 0.5) * 900.0 * if s & 1 == 0 { 1.0 } else { 0.01 }
        })
        .collect()
}

#[test]
fn dots_at_once_are_bit_identical_to_dot() {
    // The shared models' f (57, 63, 123), lengths below, at and between chunks of eight.
    for n in [57, 63, 123, 1, 7, 8, 9, 16, 0] {
        let r = values(n, n as u64 + 3);
        let rows: Vec<Vec<f32>> = (0..DOTS_AT_ONCE)
            .map(|i| values(n + i % 2, 100 + i as u64))
            .collect();
        let v: [&[f32]; DOTS_AT_ONCE] = std::array::from_fn(|i| &rows[i][..]);
        #[cfg(target_arch = "x86_64")]
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: the CPU has AVX2 (checked above).
            let g = unsafe { dots_at_once_avx2(&r, &v) };
            for i in 0..DOTS_AT_ONCE {
                let want = dot(&v[i][..n], &r);
                assert_eq!(g[i].to_bits(), want.to_bits(), "n {n} row {i}");
            }
        }
    }
}

#[test]
fn the_residual_is_bit_identical_to_the_scalar_one() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        for n in [123, 63, 57, 1, 3, 4, 5, 0] {
            let mean = values(n, 7 + n as u64);
            // f64 values no f32 holds, of every size, with some exactly a mean's.
            let x: Vec<f64> = values(n, 900 + n as u64)
                .iter()
                .zip(&mean)
                .enumerate()
                .map(|(i, (&v, &m))| match i % 3 {
                    0 => v as f64 * 1.000_000_123_456_7 + 1e-9,
                    1 => m as f64,
                    _ => v as f64 * 1e5 + 0.333_333_333_333,
                })
                .collect();
            let mut r = vec![0f32; n];
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { residual_avx2(&x, &mean, &mut r) };
            for i in 0..n {
                let want = (x[i] - mean[i] as f64) as f32;
                assert_eq!(r[i].to_bits(), want.to_bits(), "n {n} i {i}");
            }
            // With missing markers (every 4th, the first), as the scalar path masks them.
            let miss: Vec<bool> = (0..n / 3).map(|j| j % 4 == 0).collect();
            let (x, mean) = (&x[..3 * miss.len()], &mean[..3 * miss.len()]);
            let mut r = Vec::new();
            assert!(masked_residual(x, mean, &miss, &mut r));
            for (i, &v) in r.iter().enumerate() {
                let want = if miss[i / 3] {
                    0.0
                } else {
                    (x[i] - mean[i] as f64) as f32
                };
                assert_eq!(v.to_bits(), want.to_bits(), "n {n} i {i} masked");
            }
        }
    }
}

#[test]
fn the_projection_error_is_bit_identical_to_the_dot_path() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // d = 0, within the first round of eight (r and 7 rows), exactly it, and beyond.
        for (f, d) in [(63, 0), (63, 6), (123, 7), (57, 8), (123, 15), (9, 20)] {
            let r = values(f, f as u64);
            // Small rows, so the error stays positive (not clipped to 0 on both paths).
            let basis: Vec<f32> = values(f * d, d as u64 + 11)
                .iter()
                .map(|v| v * 1e-4)
                .collect();
            let mut want = dot(&r, &r) as f64;
            for row in basis.chunks_exact(f) {
                let c = dot(row, &r) as f64;
                want -= c * c;
            }
            // SAFETY: the CPU has AVX2 (checked above).
            let (got, rr) = unsafe { projection_error_avx2(&r, &basis) };
            assert_eq!(rr.to_bits(), (dot(&r, &r) as f64).to_bits(), "f {f} d {d}");
            assert!(want > 0.0, "f {f} d {d}: {want}");
            assert_eq!(got.to_bits(), want.to_bits(), "f {f} d {d}");
        }
    }
}

#[test]
fn lane_group_scores_are_bit_identical_to_the_scalar_ranking() {
    let (nl, d) = (37, 6);
    let s = Scorer {
        nl,
        d,
        f: 0,
        w: None,
        mu2: values(nl, 5).iter().map(|v| v.abs()).collect(),
        bmu: values(nl * d, 6),
        slack: Vec::new(),
    };
    #[cfg(target_arch = "x86_64")]
    if !std::arch::is_x86_feature_detected!("avx2") {
        return;
    }
    #[cfg(not(target_arch = "x86_64"))]
    return;
    for (lanes, n) in [
        (LANES, LANES),
        (LANES, 3),
        (2 * LANES, 2 * LANES),
        (2 * LANES, 13),
    ] {
        let yg = values(nl * (d + 1) * lanes, lanes as u64 + n as u64);
        let x2: Vec<f32> = values(n, 9).iter().map(|v| v * v).collect();
        let mut got = vec![0f32; n * nl];
        // SAFETY: the CPU has AVX2 (checked above).
        #[cfg(target_arch = "x86_64")]
        unsafe {
            if lanes == LANES {
                group_scores_avx2::<LANES>(&s, &yg, &x2, &mut got);
            } else {
                group_scores_avx2::<{ 2 * LANES }>(&s, &yg, &x2, &mut got);
            }
        }
        for j in 0..n {
            for l in 0..nl {
                let y = |r: usize| yg[(l * (d + 1) + r) * lanes + j];
                let want = ranked_error(x2[j], s.mu2[l], &s.bmu[l * d..(l + 1) * d], y);
                assert_eq!(
                    got[j * nl + l].to_bits(),
                    want.to_bits(),
                    "frame {j} leaf {l}"
                );
            }
        }
    }
}

#[test]
fn the_lane_ranking_is_bit_identical_to_sgemm() {
    // Shapes of the shared models (f = 57, 63, 123) and odd ones: rows not a multiple of
    // eight, frames not a multiple of a vector.
    for (rows, f, b) in [
        (7 * 37, 63, 13),
        (7 * 5, 123, 1),
        (7 * 1447, 57, 9),
        (3, 5, 5),
    ] {
        let w = values(rows * f, rows as u64);
        let x = values(b * f, f as u64 + 7);
        let want = sgemm_rows(&w, rows, f, &x, b);
        if !fma_available() {
            // The lane kernel is never used here: the ranking is `sgemm_rows` itself.
            continue;
        }
        let rows: Vec<&[f32]> = w.chunks_exact(f).collect();
        let mut widths = vec![false];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            widths.push(true);
        }
        for wide in widths {
            let (got, lanes) = lane_products_with(&rows, f, &x, b, wide);
            for j in 0..b {
                for r in 0..rows.len() {
                    let a = got[(j / lanes) * rows.len() * lanes + r * lanes + j % lanes];
                    let e = want[j * rows.len() + r];
                    assert_eq!(a.to_bits(), e.to_bits(), "row {r} frame {j} (wide {wide})");
                }
            }
        }
    }
}

/// Orthonormal rows in f64 (Gram-Schmidt), as f32, `perturb` off orthonormal.
fn random_basis(rng: &mut impl rand::Rng, f: usize, d: usize, perturb: f64) -> Vec<f32> {
    let mut rows: Vec<Vec<f64>> = Vec::new();
    while rows.len() < d {
        let mut v: Vec<f64> = (0..f).map(|_| rng.gen_range(-1.0..1.0)).collect();
        for u in &rows {
            let c: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= c * b);
        }
        let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if n > 1e-3 {
            rows.push(v.iter().map(|a| a / n).collect());
        }
    }
    rows.iter()
        .flatten()
        .map(|&b| (b + rng.gen_range(-1.0..1.0) * perturb) as f32)
        .collect()
}

/// The bound is at most the exact error, on random leaves (orthonormal and not, `d` 0-8,
/// the shared models' `f`) and frames near their subspace and far from it (where f32
/// rounding is most of the error), moved by nothing to far more than the error; and it is
/// not vacuous (often above half the exact error).
#[test]
fn the_lower_bound_is_at_most_the_exact_error() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(71);
    let (mut tight, cases) = (0, 6000);
    for case in 0..cases {
        let f = [57, 63, 123, 9, 3][case % 5];
        let d = rng.gen_range(0..=8.min(f));
        let perturb = [0.0, 1e-6, 1e-3, 3e-2][rng.gen_range(0..4)];
        let basis = random_basis(&mut rng, f, d, perturb);
        let mean: Vec<f32> = (0..f).map(|_| rng.gen_range(-500.0..500.0)).collect();
        let inside = [0.0, 100.0, 1000.0][rng.gen_range(0..3)];
        let off = [0.0, 1e-3, 1.0, 30.0, 300.0][rng.gen_range(0..5)];
        let mut x_ref: Vec<f64> = mean
            .iter()
            .map(|&m| m as f64 + off * rng.gen_range(-1.0..1.0))
            .collect();
        for row in basis.chunks_exact(f) {
            let c = inside * rng.gen_range(-1.0..1.0);
            x_ref
                .iter_mut()
                .zip(row)
                .for_each(|(x, &b)| *x += c * b as f64);
        }
        let step = [0.0, 1e-6, 1e-2, 1.0, 30.0, 300.0][rng.gen_range(0..6)];
        let x: Vec<f64> = x_ref
            .iter()
            .map(|&v| v + step * rng.gen_range(-1.0..1.0))
            .collect();
        let miss = vec![false; f / 3];
        let mut r = Vec::new();
        let (e_ref, rr) = residual_error2(&x_ref, &mean, &basis, &miss, &mut r);
        let (e, _) = residual_error2(&x, &mean, &basis, &miss, &mut r);
        let lb = error_lower_bound(e_ref, rr, distance(&x, &x_ref), error_slack(&basis, f, d));
        assert!(
            lb <= e,
            "case {case}: bound {lb} above exact {e} (f {f} d {d})"
        );
        tight += (lb > 0.5 * e) as usize;
    }
    assert!(tight > cases / 10, "{tight} of {cases}");
}

/// The lazy choice is the exhaustive one: a model of one sample take, the leaves of other
/// sample takes (every frame, every 4th: 30 fps, and with noise of 5-60 mm on every
/// coordinate), stickiness 1-3, ε 10 and 60 mm (half the budget then often holds): the
/// same leaves, switches and misfits, with exact errors skipped.
#[test]
fn the_lazy_choice_is_the_exhaustive_one() {
    use rand::{Rng, SeedableRng};
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/data/sample/c3d/");
    let load =
        |t: &str| crate::formats::load(std::path::Path::new(&format!("{dir}{t}.c3d"))).unwrap();
    let train = [load("02_01")];
    let labels = crate::model::default_marker_set(&train);
    let set = crate::model::TrainingSet::build(&train, &labels).unwrap();
    let cfg = crate::model::TrainConfig::default();
    let (model, _) = crate::model::train(&set, &cfg, &crate::model::NoProgress).unwrap();
    let g = Geometry::new(&model);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut skipped = 0;
    for t in ["07_12", "01_01"] {
        let sel = load(t).select(&model.labels).unwrap();
        let opts = EncodeOptions::default();
        let prep = super::super::prepare::prepare(&g, &sel, 10.0, 2.0, 0.004, &opts).unwrap();
        let (m, f) = (g.markers, g.f);
        for (every, noise) in [(1, 0.0), (4, 0.0), (4, 5.0), (1, 20.0), (2, 60.0)] {
            let frames: Vec<usize> = (0..prep.frames).step_by(every).collect();
            let mut local = Vec::new();
            let (mut missing, mut root_ok) = (Vec::new(), Vec::new());
            for &fr in &frames {
                local.extend(
                    prep.local[fr * f..(fr + 1) * f]
                        .iter()
                        .map(|&v| v + noise * rng.gen_range(-1.0..1.0)),
                );
                missing.extend_from_slice(&prep.missing[fr * m..(fr + 1) * m]);
                root_ok.push(prep.root_ok[fr]);
            }
            for stick in [1.0, 1.2, 1.5, 3.0] {
                for tol in [10.0, 60.0] {
                    let o = EncodeOptions {
                        leaf_stickiness: stick,
                        ..EncodeOptions::default()
                    };
                    let args = (&g, &local[..], &missing[..], &root_ok[..], tol, &o);
                    let (lazy, s) =
                        choose_leaves_with(args.0, args.1, args.2, args.3, args.4, args.5, true);
                    let (full, _) =
                        choose_leaves_with(args.0, args.1, args.2, args.3, args.4, args.5, false);
                    let what = format!("{t} every {every} noise {noise} stick {stick} ε {tol}");
                    assert_eq!(lazy.leaf, full.leaf, "{what}");
                    assert_eq!(lazy.switches, full.switches, "{what}");
                    assert_eq!(lazy.misfit, full.misfit, "{what}");
                    skipped += s;
                }
            }
        }
    }
    assert!(skipped > 1000, "{skipped} exact errors skipped");
}
