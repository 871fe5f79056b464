//! §5.1 compression: the error bound on every frame of real, unseen and synthetic takes, missing
//! markers and missing roots, the stream's metadata, wrong-model / corrupt / truncated input
//! (fuzzed, never a panic), the baseline, and the C3D that decompress writes.

use mocapdb::codec::{self, decode, encode, CodecError, EncodeOptions, Entropy, LeafSearch, Steps};
use mocapdb::formats::{self, c3d};
use mocapdb::model::{self, artifact, Model, NoProgress, TrainConfig, TrainingSet};
use mocapdb::take::Take;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::ops::Range;
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;

mod common;
use common::{root, shared};

fn load(path: &Path) -> Take {
    formats::load(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn sample(name: &str) -> Take {
    load(&root().join(format!("data/sample/c3d/{name}.c3d")))
}

fn train(takes: &[Take]) -> Model {
    let labels = model::default_marker_set(takes);
    let set = TrainingSet::build(takes, &labels).unwrap();
    model::train(&set, &TrainConfig::default(), &NoProgress)
        .unwrap()
        .0
}

const SAMPLE: [&str; 6] = ["01_01", "02_01", "02_05", "07_01", "07_12", "85_02"];

/// The bundled sample's takes and a model trained on all of them.
fn sample_model() -> &'static (Vec<Take>, Model) {
    static M: OnceLock<(Vec<Take>, Model)> = OnceLock::new();
    M.get_or_init(|| {
        let takes: Vec<Take> = SAMPLE.iter().map(|n| sample(n)).collect();
        let m = train(&takes);
        (takes, m)
    })
}

/// A model trained on the sample's three walks only.
fn walk_model() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| train(&[sample("02_01"), sample("07_01"), sample("07_12")]))
}

/// Checks the decoded take against the original independently of the codec's own statistics:
/// same labels, fps, name, missing mask; every frame within `tol` RMS over its present markers.
/// Returns the largest frame RMS.
fn check_round_trip(model: &Model, take: &Take, bytes: &[u8], tol: f64) -> f64 {
    check_decoded(model, take, &decode(model, bytes).unwrap(), tol)
}

fn check_decoded(model: &Model, take: &Take, out: &Take, tol: f64) -> f64 {
    let sel = take.select(&model.labels).unwrap();
    assert_eq!(out.labels, model.labels);
    assert_eq!(out.fps, take.fps);
    assert_eq!(out.name, take.name);
    assert_eq!(out.frames(), sel.frames());
    let m = model.labels.len();
    let mut worst = 0.0f64;
    for fr in 0..sel.frames() {
        let (mut e2, mut k) = (0.0, 0);
        for j in 0..m {
            let p = sel.position(fr, j);
            let miss = sel.is_missing(fr, j) || p.iter().any(|v| !v.is_finite());
            assert_eq!(
                out.is_missing(fr, j),
                miss,
                "{} frame {fr} marker {j}",
                take.name
            );
            if miss {
                assert_eq!(out.position(fr, j), [0.0; 3]);
                continue;
            }
            let q = out.position(fr, j);
            e2 += (0..3)
                .map(|a| (p[a] as f64 - q[a] as f64).powi(2))
                .sum::<f64>();
            k += 1;
        }
        if k > 0 {
            let rms = (e2 / k as f64).sqrt();
            assert!(rms <= tol, "{} frame {fr}: {rms} mm > ε = {tol}", take.name);
            worst = worst.max(rms);
        }
    }
    worst
}

fn encode_checked(model: &Model, take: &Take, opts: &EncodeOptions) -> codec::Encoded {
    let enc = encode(model, take, opts).unwrap_or_else(|e| panic!("{}: {e}", take.name));
    let tol = opts.tolerance_mm.unwrap_or(model.params.tolerance_mm);
    let worst = check_round_trip(model, take, &enc.bytes, tol);
    assert!(
        (worst - enc.stats.max_frame_rms_mm).abs() < 1e-9,
        "{worst} vs stats"
    );
    assert_eq!(enc.stats.bytes.total, enc.bytes.len());
    check_carried(model, take, &enc);
    enc
}

/// What `Encoded` carries is what decoding the stream gives and the errors measured on it:
/// the decoded take sample for sample, and each frame's RMS over its present markers.
fn check_carried(model: &Model, take: &Take, enc: &codec::Encoded) {
    let again = decode(model, &enc.bytes).unwrap();
    assert_eq!(
        enc.decoded.positions_mm, again.positions_mm,
        "{}",
        take.name
    );
    assert_eq!(enc.decoded.missing, again.missing);
    assert_eq!(
        (&enc.decoded.name, enc.decoded.fps, &enc.decoded.labels),
        (&again.name, again.fps, &again.labels)
    );
    let sel = take.select(&model.labels).unwrap();
    let m = model.labels.len();
    assert_eq!(enc.frame_rms_mm.len(), sel.frames());
    for (fr, &said) in enc.frame_rms_mm.iter().enumerate() {
        let (mut e2, mut k) = (0.0, 0);
        for j in (0..m).filter(|&j| !again.missing[fr * m + j]) {
            let i = (fr * m + j) * 3;
            e2 += (0..3)
                .map(|a| {
                    (again.positions_mm[i + a] as f64 - sel.positions_mm[i + a] as f64).powi(2)
                })
                .sum::<f64>();
            k += 1;
        }
        let rms = if k == 0 { 0.0 } else { (e2 / k as f64).sqrt() };
        assert!((rms - said).abs() < 1e-9, "frame {fr}: {rms} vs {said}");
    }
    let max = enc.frame_rms_mm.iter().copied().fold(0.0, f64::max);
    assert_eq!(max, enc.stats.max_frame_rms_mm);
}

#[test]
fn every_frame_of_the_training_takes_is_within_the_bound_and_beats_the_baseline() {
    let (takes, m) = sample_model();
    let (mut ours, mut base) = (0, 0);
    for t in takes {
        let enc = encode_checked(m, t, &EncodeOptions::default());
        let s = &enc.stats;
        let b = codec::baseline_quantized_delta_zstd(t, &m.labels, s.tolerance_mm);
        eprintln!(
            "{}: {} bytes, {:.1}:1, max {:.2} mm, baseline {:.1}:1",
            s.take, s.bytes.total, s.ratio, s.max_frame_rms_mm, b.ratio
        );
        assert!(s.ratio > 30.0, "{}: {:.1}:1", s.take, s.ratio);
        assert!(
            s.bytes.total < b.bytes,
            "{}: {} vs baseline {}",
            s.take,
            s.bytes.total,
            b.bytes
        );
        ours += s.bytes.total;
        base += b.bytes;
    }
    assert!(ours * 2 < base, "{ours} vs baseline {base}");
}

#[test]
fn takes_unlike_the_training_walks_keep_the_bound() {
    let m = walk_model();
    for name in ["85_02", "01_01"] {
        let t = sample(name);
        let enc = encode_checked(m, &t, &EncodeOptions::default());
        let s = &enc.stats;
        eprintln!(
            "walk model, {name}: {:.1}:1, max {:.2} mm, {} residual frames, {} misfit",
            s.ratio, s.max_frame_rms_mm, s.escapes.residual_frames, s.escapes.leaf_misfit_frames
        );
        // The walks' leaves cannot hold a jump: nearly every frame escapes, and still decodes.
        assert!(s.escapes.leaf_misfit_frames * 2 > s.frames);
        assert!(s.ratio > 20.0, "{:.1}", s.ratio);
    }
}

/// `take` with its markers' trajectories permuted among the labels (the root markers too).
fn scrambled(take: &Take, seed: u64) -> Take {
    let p = take.points();
    let mut perm: Vec<usize> = (0..p).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in (1..p).rev() {
        perm.swap(i, rng.gen_range(0..=i));
    }
    let mut out = take.clone();
    for fr in 0..take.frames() {
        for (j, &src) in perm.iter().enumerate() {
            let (a, b) = ((fr * p + j) * 3, (fr * p + src) * 3);
            out.positions_mm[a..a + 3].copy_from_slice(&take.positions_mm[b..b + 3]);
            out.missing[fr * p + j] = take.missing[fr * p + src];
        }
    }
    out.name = format!("{}-scrambled", take.name);
    out
}

#[test]
fn synthetic_weird_takes_keep_the_bound() {
    let (_, m) = sample_model();
    let base = sample("02_05");
    let mut mirrored = base.clone();
    for v in mirrored.positions_mm.chunks_exact_mut(3) {
        v[0] = -v[0];
    }
    mirrored.name = "mirrored".into();
    let mut reversed = base.clone();
    let (n, p) = (base.frames(), base.points());
    for fr in 0..n {
        let src = n - 1 - fr;
        reversed.positions_mm[fr * p * 3..(fr + 1) * p * 3]
            .copy_from_slice(&base.positions_mm[src * p * 3..(src + 1) * p * 3]);
        reversed.missing[fr * p..(fr + 1) * p]
            .copy_from_slice(&base.missing[src * p..(src + 1) * p]);
    }
    reversed.name = "reversed".into();
    // Pure noise: every marker uniform in a 4 m box, independently every frame.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut noise = base.clone();
    noise.positions_mm.truncate(300 * p * 3);
    noise.missing.truncate(300 * p);
    for v in noise.positions_mm.iter_mut() {
        *v = rng.gen_range(-2000.0..2000.0);
    }
    noise.name = "noise".into();
    // Far from the origin: coordinates around 1 km (f32 spacing 1/16 mm).
    let mut far = base.clone();
    for v in far.positions_mm.iter_mut() {
        *v += 1e6;
    }
    far.name = "far".into();
    // Around 100 km the f32 spacing (8 mm) leaves no room for ε = 10 mm: a clear refusal.
    let mut too_far = base.clone();
    for v in too_far.positions_mm.iter_mut() {
        *v += 1e8;
    }
    assert!(matches!(
        encode(m, &too_far, &EncodeOptions::default()),
        Err(CodecError::Unrepresentable(_))
    ));
    for t in [scrambled(&base, 3), mirrored, reversed, noise, far] {
        let enc = encode_checked(m, &t, &EncodeOptions::default());
        eprintln!(
            "{}: {:.1}:1, max {:.2} mm",
            t.name, enc.stats.ratio, enc.stats.max_frame_rms_mm
        );
    }
}

/// `take` with random missing samples, whole frames without root markers, and a gap of frames
/// with nothing present.
fn with_gaps(take: &Take, seed: u64) -> Take {
    let mut t = take.clone();
    let p = t.points();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let root_markers: Vec<usize> = ["LFWT", "RFWT", "LBWT", "RBWT"]
        .iter()
        .map(|l| t.point_index(l).unwrap())
        .collect();
    for fr in 0..t.frames() {
        for j in 0..p {
            if rng.gen_bool(0.03) {
                t.missing[fr * p + j] = true;
            }
        }
        // Runs of frames whose root is missing.
        if (fr / 25) % 7 == 3 {
            t.missing[fr * p + root_markers[fr % 4]] = true;
        }
        if (40..46).contains(&fr) {
            for j in 0..p {
                t.missing[fr * p + j] = true;
            }
        }
    }
    // A missing sample may hold anything, including NaN.
    t.positions_mm[3 * (10 * p + 5)] = f32::NAN;
    t.name = format!("{}-gaps", take.name);
    t
}

#[test]
fn missing_markers_and_missing_roots_round_trip_with_their_mask() {
    let (_, m) = sample_model();
    for (name, seed) in [("07_12", 1), ("85_02", 2)] {
        let t = with_gaps(&sample(name), seed);
        let enc = encode_checked(m, &t, &EncodeOptions::default());
        let s = &enc.stats;
        assert!(s.escapes.raw_frames > 0, "{name}: no frame without root");
        eprintln!(
            "{}: {:.1}:1, {} raw frames, mask {} bytes",
            t.name, s.ratio, s.escapes.raw_frames, s.bytes.missing_mask
        );
    }
    // The first frames without a root, and a take that never has one.
    let mut t = sample("02_01");
    let p = t.points();
    let lfwt = t.point_index("LFWT").unwrap();
    for fr in 0..20 {
        t.missing[fr * p + lfwt] = true;
    }
    encode_checked(m, &t, &EncodeOptions::default());
    for fr in 0..t.frames() {
        t.missing[fr * p + lfwt] = true;
    }
    let enc = encode_checked(m, &t, &EncodeOptions::default());
    assert_eq!(enc.stats.escapes.raw_frames, t.frames());
}

#[test]
fn options_entropy_coders_and_edge_cases() {
    let (_, m) = sample_model();
    let t = sample("07_01");
    // A tighter ε than the model's, zstd instead of the range coder, no search, tree leaves.
    let opts = [
        EncodeOptions {
            tolerance_mm: Some(4.0),
            ..Default::default()
        },
        EncodeOptions {
            entropy: Entropy::Zstd,
            ..Default::default()
        },
        EncodeOptions {
            search: false,
            leaf_search: LeafSearch::Tree,
            ..Default::default()
        },
        EncodeOptions {
            search: false,
            leaf_search: LeafSearch::Neighbourhood(2),
            steps: Steps {
                extra_vectors: Some(8),
                residual_mm: Some(100.0),
                ..Default::default()
            },
            velocity_gain: 0.0,
            root_smoothing: 0,
            ..Default::default()
        },
    ];
    let mut sizes = Vec::new();
    for o in &opts {
        let enc = encode_checked(m, &t, o);
        sizes.push(enc.stats.bytes.total);
    }
    eprintln!("ε 4 mm, zstd, tree leaves, 8 extra vectors: {sizes:?}");
    let range = encode(m, &t, &EncodeOptions::default()).unwrap();
    assert!(
        range.stats.bytes.total < sizes[1],
        "range coder not smaller than zstd"
    );

    // ε above the model's, and a take without the model's markers, are refused.
    let bad = EncodeOptions {
        tolerance_mm: Some(m.params.tolerance_mm * 2.0),
        ..Default::default()
    };
    assert!(matches!(
        encode(m, &t, &bad),
        Err(CodecError::InvalidOptions(_))
    ));
    let lacking = t.select(&m.labels[1..]).unwrap();
    match encode(m, &lacking, &EncodeOptions::default()) {
        Err(CodecError::MissingMarkers { lacking, .. }) => {
            assert_eq!(lacking, vec![m.labels[0].clone()])
        }
        r => panic!("expected MissingMarkers, got {:?}", r.map(|e| e.stats)),
    }
    // No frames, one frame.
    let mut empty = t.clone();
    empty.positions_mm.clear();
    empty.missing.clear();
    let enc = encode_checked(m, &empty, &EncodeOptions::default());
    assert_eq!(decode(m, &enc.bytes).unwrap().frames(), 0);
    let mut one = t.clone();
    one.positions_mm.truncate(3 * t.points());
    one.missing.truncate(t.points());
    encode_checked(m, &one, &EncodeOptions::default());
}

#[test]
fn held_out_cmu_takes_keep_the_bound_and_beat_the_baseline() {
    let Some(dir) = shared("cmu/c3d") else {
        return;
    };
    let files = formats::collect_inputs(&[dir]).unwrap();
    let takes: Vec<Take> = files.iter().map(|f| load(f)).collect();
    let (mut ours, mut base) = (0usize, 0usize);
    for i in 0..takes.len() {
        let rest: Vec<Take> = takes
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, t)| t.clone())
            .collect();
        let m = train(&rest);
        let enc = encode_checked(&m, &takes[i], &EncodeOptions::default());
        let s = &enc.stats;
        let b = codec::baseline_quantized_delta_zstd(&takes[i], &m.labels, s.tolerance_mm);
        eprintln!(
            "held out {}: {:.1}:1 (baseline {:.1}:1), max {:.2} mm",
            s.take, s.ratio, b.ratio, s.max_frame_rms_mm
        );
        assert!(s.ratio >= 30.0, "{}: {:.1}:1", s.take, s.ratio);
        ours += s.bytes.total;
        base += b.bytes;
    }
    assert!(ours < base, "held out: {ours} bytes vs baseline {base}");
}

#[test]
fn shared_bvh_takes_keep_the_bound() {
    let Some(dir) = shared("cmu/bvh") else {
        return;
    };
    let files = formats::collect_inputs(&[dir]).unwrap();
    let takes: Vec<Take> = files.iter().take(6).map(|f| load(f)).collect();
    let m = train(&takes[1..]);
    for t in &takes[..2] {
        let enc = encode_checked(&m, t, &EncodeOptions::default());
        eprintln!("bvh {}: {:.1}:1", t.name, enc.stats.ratio);
    }
}

#[test]
fn wrong_model_corrupt_truncated_and_newer_streams_are_clear_errors() {
    let (_, m) = sample_model();
    let t = sample("07_12");
    let bytes = encode(m, &t, &EncodeOptions::default()).unwrap().bytes;
    // Another model.
    let other = walk_model();
    assert!(matches!(
        decode(other, &bytes),
        Err(CodecError::WrongModel { .. })
    ));
    // Not a stream.
    assert!(matches!(
        decode(m, b"hello world, not a stream"),
        Err(CodecError::NotACodecStream)
    ));
    assert!(matches!(decode(m, &[]), Err(CodecError::NotACodecStream)));
    // Truncated anywhere.
    for cut in [4, 10, 23, 24, 40, bytes.len() / 2, bytes.len() - 1] {
        let e = decode(m, &bytes[..cut]).unwrap_err();
        assert!(matches!(e, CodecError::Truncated(_)), "cut {cut}: {e}");
    }
    // A flipped payload byte.
    let mut flipped = bytes.clone();
    let i = bytes.len() - 7;
    flipped[i] ^= 0x10;
    assert!(matches!(decode(m, &flipped), Err(CodecError::Checksum)));
    // A newer format.
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&(codec::FORMAT_VERSION + 1).to_le_bytes());
    let e = decode(m, &newer).unwrap_err();
    assert!(matches!(e, CodecError::Newer { .. }));
    assert!(e.to_string().contains("newer"), "{e}");
    // Trailing garbage.
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(decode(m, &longer), Err(CodecError::Corrupt(_))));
}

/// Decodes the stream fixture `file` (format `version`, written by an older build from
/// `data/sample/c3d/07_12.c3d` with `tests/fixtures/model-v2.bin`, ε = 60 mm) and checks it
/// against what that build reported (max frame and overall RMS, mm), then that `range` decodes
/// alone to the same frames.
fn check_old_format(file: &str, version: u32, max_rms: f64, overall_rms: f64, range: Range<usize>) {
    let model = artifact::load(&root().join("tests/fixtures/model-v2.bin")).unwrap();
    let bytes = std::fs::read(root().join("tests/fixtures").join(file)).unwrap();
    assert_eq!(
        &bytes[8..12],
        &version.to_le_bytes(),
        "a format {version} stream"
    );
    let out = decode(&model, &bytes).unwrap();
    let take = sample("07_12");
    let worst = check_decoded(&model, &take, &out, 60.0);
    assert!((worst - max_rms).abs() < 1e-3, "max frame RMS {worst}");
    let sel = take.select(&model.labels).unwrap();
    let (mut e2, mut k) = (0.0, 0usize);
    for (i, (&a, &b)) in out.positions_mm.iter().zip(&sel.positions_mm).enumerate() {
        if !out.missing[i / 3] {
            e2 += (a as f64 - b as f64).powi(2);
            k += 1;
        }
    }
    let rms = (e2 / (k / 3) as f64).sqrt();
    assert!((rms - overall_rms).abs() < 1e-3, "overall RMS {rms}");
    let f = 3 * model.labels.len();
    let part = codec::decode_range(&model, &bytes, range.clone()).unwrap();
    assert_eq!(
        part.positions_mm,
        out.positions_mm[range.start * f..range.end * f]
    );
}

#[test]
fn format_1_streams_written_before_key_frames_still_decode() {
    // Written by the build before format 2 (main at 951164c): `mocapdb compress --model
    // tests/fixtures/model-v2.bin --input data/sample/c3d/07_12.c3d`, which reported max frame
    // RMS 59.988 mm, overall RMS 54.035 mm (ε = 60 mm). A range decodes too (one block).
    check_old_format("codec-v1-07_12.mcz", 1, 59.988, 54.035, 100..140);
}

#[test]
fn format_2_streams_written_before_warming_contexts_still_decode() {
    // Written by the build before format 3 (main at d7f3ccd): `mocapdb compress --model
    // tests/fixtures/model-v2.bin --input data/sample/c3d/07_12.c3d --key-interval 100`, which
    // reported max frame RMS 59.844 mm, overall RMS 50.181 mm (ε = 60 mm), 3 blocks. A range
    // across a key frame decodes from its blocks alone.
    check_old_format("codec-v2-07_12.mcz", 2, 59.844, 50.181, 90..210);
}

#[test]
fn format_3_preamble_stores_only_the_settings_that_differ_from_the_defaults() {
    let (_, m) = sample_model();
    let t = sample("07_12");
    let plain = EncodeOptions {
        search: false,
        ..Default::default()
    };
    let a = encode_checked(m, &t, &plain);
    assert_eq!(a.stats.format_version, 3);
    assert_eq!(a.stats.key_interval, t.frames(), "one block");
    // The preamble without its block table (one varint: the block's length).
    let preamble = |e: &codec::Encoded| {
        let b = &e.stats.bytes;
        let body = b.total - b.header - b.extra_basis;
        b.header - (64 - (body as u64).leading_zeros() as usize).div_ceil(7)
    };
    // Another drift and coefficient step: the preamble carries them (3 + 1 f32 more), and the
    // stream decodes under them (encode_checked decodes it and checks every frame).
    let other = EncodeOptions {
        velocity_gain: 0.5,
        steps: Steps {
            coef_mm: Some(13.25),
            ..Default::default()
        },
        ..plain.clone()
    };
    let b = encode_checked(m, &t, &other);
    assert_eq!(b.stats.steps.coef_mm, 13.25);
    assert!((b.stats.steps.velocity_gain - 0.5).abs() < 1e-9);
    assert_eq!(preamble(&b), preamble(&a) + 16);
    // An ε that is not an f32 is stored whole (f64), and its derived steps still match.
    let odd = EncodeOptions {
        tolerance_mm: Some(m.params.tolerance_mm * 0.7000000001),
        ..plain
    };
    let c = encode_checked(m, &t, &odd);
    assert_eq!(preamble(&c), preamble(&a) + 4);
}

#[test]
fn key_frames_let_a_range_of_frames_decode_alone() {
    let (_, m) = sample_model();
    let t = sample("07_01");
    let opts = |k: Option<usize>| EncodeOptions {
        key_interval: k,
        ..Default::default()
    };
    let enc = encode_checked(m, &t, &opts(Some(50)));
    assert_eq!(enc.stats.format_version, codec::FORMAT_VERSION);
    assert_eq!(enc.stats.key_interval, 50);
    let n = enc.decoded.frames();
    let f = 3 * m.labels.len();
    for (a, b) in [
        (0, n),
        (100, 180),
        (149, 151),
        (0, 1),
        (n - 1, n),
        (37, 37),
        (n, n),
    ] {
        let part = codec::decode_range(m, &enc.bytes, a..b).unwrap();
        assert_eq!(part.frames(), b - a, "{a}..{b}");
        assert_eq!(
            part.positions_mm,
            enc.decoded.positions_mm[a * f..b * f],
            "{a}..{b}"
        );
        assert_eq!(part.missing, enc.decoded.missing[a * f / 3..b * f / 3]);
    }
    // The end is clipped to the take; a start beyond it is an error.
    let tail = codec::decode_range(m, &enc.bytes, n - 5..n + 100).unwrap();
    assert_eq!(tail.frames(), 5);
    assert!(matches!(
        codec::decode_range(m, &enc.bytes, n + 1..n + 2),
        Err(CodecError::InvalidOptions(_))
    ));
    // One block for the whole take, and the default; key frames cost some bytes.
    let whole = encode_checked(m, &t, &opts(Some(0)));
    assert_eq!(whole.stats.key_interval, n);
    let default = encode_checked(m, &t, &opts(None));
    assert_eq!(
        default.stats.key_interval,
        n.min(codec::DEFAULT_KEY_INTERVAL)
    );
    assert!(whole.stats.bytes.total < enc.stats.bytes.total);
    // The parts add up to the stream within rounding.
    let b = &default.stats.bytes;
    let sum = b.header
        + b.extra_basis
        + b.missing_mask
        + b.root_trajectory
        + b.leaf_ids
        + b.coefficients
        + b.residual_escapes
        + b.raw_escapes;
    assert!(sum.abs_diff(b.total) <= 6, "{sum} against {}", b.total);
    assert!(matches!(
        encode(m, &t, &opts(Some(codec::MAX_KEY_INTERVAL + 1))),
        Err(CodecError::InvalidOptions(_))
    ));
}

/// A short stream that exercises every section: missing samples, frames without root.
fn fuzz_stream() -> &'static (Vec<u8>, Vec<u8>) {
    static S: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    S.get_or_init(|| {
        let (_, m) = sample_model();
        let mut t = with_gaps(&sample("07_12"), 9);
        let p = t.points();
        t.positions_mm.truncate(120 * p * 3);
        t.missing.truncate(120 * p);
        let range = encode(m, &t, &EncodeOptions::default()).unwrap().bytes;
        let zstd = encode(
            m,
            &t,
            &EncodeOptions {
                entropy: Entropy::Zstd,
                ..Default::default()
            },
        )
        .unwrap()
        .bytes;
        (range, zstd)
    })
}

/// Rewrites the header's CRC so that a corrupted payload reaches the parser.
fn fix_crc(bytes: &mut [u8]) {
    let crc = crc32fast::hash(&bytes[24..]);
    bytes[20..24].copy_from_slice(&crc.to_le_bytes());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(std::env::var("CODEC_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(400)))]

    #[test]
    fn corrupted_streams_never_panic(
        zstd in any::<bool>(),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..6),
        fix in any::<bool>(),
    ) {
        let (_, m) = sample_model();
        let (range, z) = fuzz_stream();
        let original = if zstd { z } else { range };
        let mut bytes = original.clone();
        for (i, x) in &flips {
            let i = i.index(bytes.len());
            bytes[i] ^= x;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len()));
        }
        if fix && bytes.len() >= 24 {
            fix_crc(&mut bytes);
        }
        let changed = bytes != *original;
        match decode(m, &bytes) {
            Ok(t) => {
                // Only a change the checksum cannot see may decode, and then to a valid take.
                prop_assert!(!changed || fix);
                prop_assert_eq!(t.positions_mm.len(), t.frames() * t.points() * 3);
                prop_assert_eq!(t.missing.len(), t.frames() * t.points());
            }
            Err(e) => {
                prop_assert!(changed);
                prop_assert!(!e.to_string().is_empty());
            }
        }
    }
}

#[test]
fn decompressed_c3d_parses_back_with_the_decoded_take() {
    let (_, m) = sample_model();
    let t = with_gaps(&sample("85_02"), 4);
    let enc = encode_checked(m, &t, &EncodeOptions::default());
    let out = decode(m, &enc.bytes).unwrap();
    let bytes = c3d::write(&out);
    let back = c3d::parse(&out.name, &bytes).unwrap();
    assert_eq!(back.labels, out.labels);
    assert_eq!(back.fps, out.fps);
    assert_eq!(back.missing, out.missing);
    for (a, b) in back.positions_mm.iter().zip(&out.positions_mm) {
        assert!((a - b).abs() <= 1e-3 * a.abs().max(1.0), "{a} vs {b}");
    }
}

#[test]
fn baseline_bounds_every_marker_and_paper_count_is_cfk_plus_nk() {
    let (takes, m) = sample_model();
    let t = &takes[1];
    for err in [1.0, 10.0] {
        let b = codec::baseline_quantized_delta_zstd(t, &m.labels, err);
        assert!(b.max_marker_error_mm <= err, "{b:?}");
        assert!(b.max_frame_rms_mm <= err);
        assert_eq!(b.raw_f32_bytes, t.frames() * 41 * 12);
        assert!(b.ratio > 5.0, "{b:?}");
    }
    let c = m.tree.leaves.len() as u64;
    let (f, k) = (m.features() as u64, m.tree.dim as u64);
    assert_eq!(codec::paper_count(m, 1000), c * f * k + 1000 * k);
}

#[test]
fn compress_and_decompress_commands_write_a_c3d() {
    let exe = env!("CARGO_BIN_EXE_mocapdb");
    let help = Command::new(exe).arg("--help").output().unwrap();
    if !String::from_utf8_lossy(&help.stdout).contains("compress") {
        eprintln!("skipping: this mocapdb binary has no compress command yet");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (model_path, packed, c3d_out) = (
        dir.path().join("m.model"),
        dir.path().join("t.mcz"),
        dir.path().join("t.c3d"),
    );
    let (_, m) = sample_model();
    artifact::save(m, &model_path).unwrap();
    let input = root().join("data/sample/c3d/07_01.c3d");
    let run = Command::new(exe)
        .args(["compress", "--json", "--model"])
        .arg(&model_path)
        .arg("--input")
        .arg(&input)
        .arg("--out")
        .arg(&packed)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(v["stats"]["max_frame_rms_mm"].as_f64().unwrap() <= 10.0);
    assert!(v["stats"]["ratio"].as_f64().unwrap() > 30.0);
    let run = Command::new(exe)
        .args(["decompress", "--model"])
        .arg(&model_path)
        .arg("--input")
        .arg(&packed)
        .arg("--out")
        .arg(&c3d_out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let mut back = c3d::parse("07_01", &std::fs::read(&c3d_out).unwrap()).unwrap();
    back.name = "07_01".into();
    check_decoded(m, &load(&input), &back, 10.0);
}
