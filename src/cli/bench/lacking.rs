//! `mocapdb bench-lacking`: how well the points a rig lacks are estimated when its take is
//! stored (`ingest::complete_lacking`, issue 26), on takes that have them.
//!
//! Protocol: for each held-out take (by take from `--model`, or by performer: a model per
//! performer trained on the others' takes), the `--hide` points (default: both toes) are
//! removed from the take as if its rig lacked them; the take is completed as an upload would
//! be, and each hidden point's estimate is compared with the truth over every frame where the
//! truth is measured. Beside it, the guess a user has without a model: the hidden point at the
//! present point nearest it (mean distance over the model's reference poses; for a toe, the
//! ankle), and that point plus the hidden point's mean offset from it in the model's
//! normalised frame (a fixed foot), carried into each frame by the root's heading.

use anyhow::Result;
use mocapdb::take::Take;
use std::io::Write;

#[derive(clap::Args)]
pub struct BenchLackingArgs {
    #[command(flatten)]
    pub held_out: super::fill::HeldOut,
    /// The points the rig is made to lack.
    #[arg(long, value_delimiter = ',', default_value = "left_toe,right_toe")]
    pub hide: Vec<String>,
}

/// Distances of one estimate from the truth, frame by frame.
#[derive(Default, Clone)]
struct Acc {
    d: Vec<f64>,
}

impl Acc {
    fn add(&mut self, a: [f32; 3], b: [f32; 3]) {
        let sq = (0..3)
            .map(|c| (a[c] as f64 - b[c] as f64).powi(2))
            .sum::<f64>();
        self.d.push(sq.sqrt());
    }
    fn rms(&self) -> f64 {
        (self.d.iter().map(|d| d * d).sum::<f64>() / self.d.len().max(1) as f64).sqrt()
    }
    /// The median distance.
    fn median(&self) -> f64 {
        let mut d = self.d.clone();
        d.sort_by(f64::total_cmp);
        d.get(d.len() / 2).copied().unwrap_or(f64::NAN)
    }
    fn show(&self) -> String {
        format!("{:.1} / {:.1}", self.rms(), self.median())
    }
}

pub fn bench_lacking(args: BenchLackingArgs) -> Result<()> {
    let start = std::time::Instant::now();
    let groups = args.held_out.groups()?;
    let hide = &args.hide;
    // Per hidden point: the model's estimate, the nearest point, the nearest point plus offset.
    let mut accs = vec![[Acc::default(), Acc::default(), Acc::default()]; hide.len()];
    let mut takes = 0;
    let mut out = std::io::stdout().lock();
    for g in &groups {
        let m = &g.model;
        let idx: Vec<usize> = hide
            .iter()
            .map(|h| {
                m.labels
                    .iter()
                    .position(|l| l == h)
                    .ok_or_else(|| anyhow::anyhow!("the model of {} has no point {h}", g.name))
            })
            .collect::<Result<_>>()?;
        let near = nearest(m, &idx);
        for take in &g.takes {
            let Some(cut) = without(take, hide) else {
                continue;
            };
            let (done, estimated) = mocapdb::ingest::complete_lacking(m, &cut)?;
            anyhow::ensure!(
                estimated.len() == hide.len(),
                "{}: estimated {estimated:?}",
                take.name
            );
            takes += 1;
            let before: Vec<usize> = accs.iter().map(|a| a[0].d.len()).collect();
            for (k, h) in hide.iter().enumerate() {
                let (Some(t), Some(d)) = (take.point_index(h), done.point_index(h)) else {
                    continue;
                };
                let (nl, offset) = &near[k];
                let tn = take.point_index(nl).expect("a model point");
                for f in 0..take.frames() {
                    if take.is_missing(f, t) || done.is_missing(f, d) || take.is_missing(f, tn) {
                        continue;
                    }
                    let truth = take.position(f, t);
                    accs[k][0].add(done.position(f, d), truth);
                    let base = take.position(f, tn);
                    accs[k][1].add(base, truth);
                    if let Some(h) = heading(m, &done, f) {
                        let (c, s) = (h.cos() as f32, h.sin() as f32);
                        let o = [
                            c * offset[0] - s * offset[1],
                            s * offset[0] + c * offset[1],
                            offset[2],
                        ];
                        accs[k][2].add([base[0] + o[0], base[1] + o[1], base[2] + o[2]], truth);
                    }
                }
            }
            if std::env::var_os("MOCAPDB_LACKING_DEBUG").is_some() {
                let rms: Vec<String> = (accs.iter().zip(&before))
                    .map(|(a, &b)| {
                        let d = &a[0].d[b..];
                        let r =
                            (d.iter().map(|d| d * d).sum::<f64>() / d.len().max(1) as f64).sqrt();
                        format!("{r:.1}")
                    })
                    .collect();
                eprintln!("{} {}: {}", g.name, take.name, rms.join(" "));
            }
        }
        writeln!(out, "{}: {} takes", g.name, g.takes.len())?;
    }
    writeln!(
        out,
        "{takes} takes; RMS / median over the frames, mm: point | model estimate | nearest point | nearest point + mean offset | frames"
    )?;
    for (k, h) in hide.iter().enumerate() {
        let [e, n, o] = &accs[k];
        writeln!(
            out,
            "{h} | {} | {} ({}) | {} | {}",
            e.show(),
            n.show(),
            groups
                .first()
                .map(|g| {
                    let i = g.model.labels.iter().position(|l| l == h).unwrap_or(0);
                    nearest(&g.model, &[i])[0].0.clone()
                })
                .unwrap_or_default(),
            o.show(),
            e.d.len()
        )?;
    }
    writeln!(out, "{:.1} s", start.elapsed().as_secs_f64())?;
    Ok(())
}

/// `take` without the `hide` points; `None` when it lacks one of them already.
fn without(take: &Take, hide: &[String]) -> Option<Take> {
    if !hide.iter().all(|h| take.labels.contains(h)) {
        return None;
    }
    let keep: Vec<String> = (take.labels.iter())
        .filter(|l| !hide.contains(l))
        .cloned()
        .collect();
    take.select(&keep).ok()
}

/// Per hidden point: the nearest model point that is not hidden (mean distance over the model's
/// reference poses) and the hidden point's mean offset from it in the normalised frame.
fn nearest(m: &mocapdb::model::Model, hidden: &[usize]) -> Vec<(String, [f32; 3])> {
    let poses = &m.reference_poses;
    let w = 3 * m.labels.len();
    let n = poses.len() / w.max(1);
    hidden
        .iter()
        .map(|&h| {
            let mut best = (f64::INFINITY, 0usize);
            for j in 0..m.labels.len() {
                if hidden.contains(&j) {
                    continue;
                }
                let mut d = 0.0;
                for p in 0..n {
                    let r = &poses[p * w..(p + 1) * w];
                    d += (0..3)
                        .map(|c| (r[3 * h + c] as f64 - r[3 * j + c] as f64).powi(2))
                        .sum::<f64>()
                        .sqrt();
                }
                if d < best.0 {
                    best = (d, j);
                }
            }
            let j = best.1;
            let mut off = [0f64; 3];
            for p in 0..n {
                let r = &poses[p * w..(p + 1) * w];
                for c in 0..3 {
                    off[c] += (r[3 * h + c] - r[3 * j + c]) as f64 / n.max(1) as f64;
                }
            }
            (
                m.labels[j].clone(),
                [off[0] as f32, off[1] as f32, off[2] as f32],
            )
        })
        .collect()
}

/// The heading of frame `f` of a take over the model's points (radians about Z), as the model
/// normalises it; `None` when a root point is missing there.
fn heading(m: &mocapdb::model::Model, done: &Take, f: usize) -> Option<f64> {
    let w = 3 * done.points();
    let h = m
        .root
        .transform(&done.positions_mm[f * w..(f + 1) * w])
        .heading_rad;
    h.is_finite().then_some(h)
}
