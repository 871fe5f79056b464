//! Background jobs: `POST /v1/model/retrain` and `POST /v1/model/rollback` start one
//! ([`Jobs`]), `GET /v1/jobs/{id}` reports it.
//!
//! A retrain job builds the next model generation on a pool of its own (half the cores, at
//! least one, so that requests keep the rest) while the service answers from the served
//! generation; then, holding the write lock (uploads wait; reads do not), it carries over the
//! takes uploaded meanwhile, switches the store, loads the new generation's index and swaps it
//! in ([`super::served::Served::swap`]). At most one job runs at a time (409 otherwise).
//!
//! Jobs are recorded in the first body's store (`Store::put_job`: a `jobs` tree, one JSON record
//! a job, written when it starts and when it ends, each write atomic and flushed), and the
//! newest [`MAX_JOBS`] are kept, finished or not; `GET /v1/jobs` lists them. A job a restart
//! (or a crash) cut short is reported `interrupted` from then on ([`Jobs::stored`]): what it
//! was building is already gone (a generation that was not switched in is swept when the store
//! opens; bodies it had switched before stay switched), and `POST /v1/model/retrain` simply
//! starts again, from the takes as stored (a retrain does not resume mid-training: training is
//! minutes, and a half-trained model is not worth a format of its own). Why the store and not
//! a file: the record then goes wherever the store goes (a backup, a compaction), and sled
//! already makes each write atomic, which a file would need a write-then-rename for.

use super::error::ApiError;
use super::AppState;
use crate::retrain::{self, Progress, RetrainError, RetrainOptions};
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::Json;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

/// Jobs remembered, finished or not (the oldest finished ones are forgotten first).
pub const MAX_JOBS: usize = 100;

/// The model jobs remembered (at most [`MAX_JOBS`]), and which one runs.
#[derive(Default)]
pub struct Jobs {
    inner: Mutex<Inner>,
    /// Where the records are kept (the first body's store); `None`: in memory only.
    store: Option<crate::store::Store>,
    /// A backup runs (`GET /v1/backup`, one at a time).
    backup: std::sync::atomic::AtomicBool,
}

#[derive(Default)]
struct Inner {
    next: u64,
    jobs: BTreeMap<u64, Arc<Job>>,
    running: Option<u64>,
}

/// One model job: what it does, its progress and outcome.
pub struct Job {
    id: u64,
    kind: String,
    started_unix_s: u64,
    progress: Progress,
    outcome: Mutex<Outcome>,
}

#[derive(Clone)]
enum Outcome {
    Running,
    Succeeded(serde_json::Value),
    Failed {
        code: String,
        message: String,
    },
    /// The service stopped while it ran.
    Interrupted,
}

/// What `interrupted` means, for a person.
const INTERRUPTED: &str = "the service stopped while this job ran: nothing it was building was switched in (a half-built generation is swept when the store opens; bodies it had switched before stay switched); POST /v1/model/retrain starts again";

/// Why a job failed, as its view says.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobError {
    /// Machine-readable `snake_case` code (`interrupted` for a job a restart cut short).
    pub code: String,
    /// What was wrong, for a person.
    pub message: String,
}

/// A job's record as stored: its view, less what only a running job has.
#[derive(Deserialize)]
struct Record {
    id: u64,
    kind: String,
    state: String,
    started_unix_s: u64,
    result: Option<serde_json::Value>,
    error: Option<JobError>,
    #[serde(default)]
    progress: StoredProgress,
}

/// A job's progress as recorded (where its last phase stood when it ended).
#[derive(Default, Deserialize)]
struct StoredProgress {
    done: usize,
    total: usize,
}

/// `GET /v1/jobs/{id}`.
#[derive(Debug, Serialize)]
pub struct JobView {
    /// The job's id, from 1, in start order.
    pub id: u64,
    /// `retrain` or `rollback`.
    pub kind: String,
    /// `running`, `succeeded`, `failed`, or `interrupted` (the service stopped while it ran).
    pub state: &'static str,
    /// `training`, `encoding`, `switching` while running; `done` after.
    pub phase: &'static str,
    /// Takes done so far, of the current phase.
    pub progress: ProgressView,
    /// When the job started, Unix time in seconds.
    pub started_unix_s: u64,
    /// The report (old vs new generation) once succeeded.
    pub result: Option<serde_json::Value>,
    /// Why it failed, once failed or interrupted.
    pub error: Option<JobError>,
}

/// `GET /v1/jobs`.
#[derive(Debug, Serialize)]
pub struct JobList {
    /// The newest [`MAX_JOBS`] jobs, newest first.
    pub jobs: Vec<JobView>,
}

/// A running job's progress in its phase.
#[derive(Debug, Serialize)]
pub struct ProgressView {
    /// Takes read (training) or encoded (encoding) so far, of `total`.
    pub done: usize,
    /// Takes the phase has in all.
    pub total: usize,
}

impl Job {
    fn view(&self) -> JobView {
        let outcome = self
            .outcome
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        let (state, result, error) = match outcome {
            Outcome::Running => ("running", None, None),
            Outcome::Succeeded(r) => ("succeeded", Some(r), None),
            Outcome::Failed { code, message } => ("failed", None, Some(JobError { code, message })),
            Outcome::Interrupted => (
                "interrupted",
                None,
                Some(JobError {
                    code: "interrupted".into(),
                    message: INTERRUPTED.into(),
                }),
            ),
        };
        JobView {
            id: self.id,
            kind: self.kind.clone(),
            state,
            phase: *self
                .progress
                .phase
                .lock()
                .unwrap_or_else(|p| p.into_inner()),
            progress: ProgressView {
                done: self.progress.done.load(Ordering::Relaxed),
                total: self.progress.total.load(Ordering::Relaxed),
            },
            started_unix_s: self.started_unix_s,
            result,
            error,
        }
    }
}

impl Jobs {
    /// Registers a job of `kind`, unless one is running (409).
    fn start(&self, kind: &'static str) -> Result<Arc<Job>, ApiError> {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(id) = inner.running {
            return Err(ApiError::new(
                StatusCode::CONFLICT,
                "job_running",
                format!("job {id} is running; one model job runs at a time (GET /v1/jobs/{id})"),
            ));
        }
        inner.next += 1;
        let id = inner.next;
        let job = Arc::new(Job {
            id,
            kind: kind.into(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            progress: Progress::default(),
            outcome: Mutex::new(Outcome::Running),
        });
        // The first answer (202) names the phase the job starts in, as later ones do.
        *job.progress.phase.lock().unwrap_or_else(|p| p.into_inner()) = match kind {
            "rollback" => "encoding",
            _ => "training",
        };
        inner.jobs.insert(id, job.clone());
        inner.running = Some(id);
        while inner.jobs.len() > MAX_JOBS {
            let oldest = *inner.jobs.keys().next().expect("not empty");
            inner.jobs.remove(&oldest);
            if let Some(store) = &self.store {
                if let Err(e) = store.remove_job(oldest) {
                    tracing::warn!(job = oldest, error = %e, "could not remove an old job's record");
                }
            }
        }
        drop(inner);
        self.record(&job);
        Ok(job)
    }

    /// The jobs recorded in `store` (the first body's), the newest [`MAX_JOBS`], and those
    /// that were running when the service stopped recorded as `interrupted`; from now on every
    /// job is recorded there.
    pub fn stored(store: crate::store::Store) -> Result<Jobs, crate::store::StoreError> {
        let mut records = store.jobs()?;
        records.sort_by_key(|(id, _)| *id);
        let mut inner = Inner {
            next: records.last().map_or(0, |(id, _)| *id),
            ..Default::default()
        };
        let keep_from = records.len().saturating_sub(MAX_JOBS);
        for (i, (id, bytes)) in records.into_iter().enumerate() {
            let record: Option<Record> = serde_json::from_slice(&bytes).ok();
            let Some(r) = record.filter(|r| r.id == id && i >= keep_from) else {
                store.remove_job(id)?;
                continue;
            };
            let outcome = match r.state.as_str() {
                "succeeded" => Outcome::Succeeded(r.result.unwrap_or_default()),
                "failed" => {
                    let e = r.error.unwrap_or(JobError {
                        code: "internal".into(),
                        message: String::new(),
                    });
                    Outcome::Failed {
                        code: e.code,
                        message: e.message,
                    }
                }
                _ => Outcome::Interrupted,
            };
            let job = Arc::new(Job {
                id,
                kind: r.kind,
                started_unix_s: r.started_unix_s,
                progress: Progress::default(),
                outcome: Mutex::new(outcome),
            });
            *job.progress.phase.lock().unwrap_or_else(|p| p.into_inner()) = "done";
            job.progress.done.store(r.progress.done, Ordering::Relaxed);
            job.progress
                .total
                .store(r.progress.total, Ordering::Relaxed);
            if r.state == "running" {
                tracing::warn!(
                    job = id,
                    "a model job was running when the service stopped: recorded as interrupted"
                );
            }
            inner.jobs.insert(id, job);
        }
        let jobs = Jobs {
            inner: Mutex::new(inner),
            store: Some(store),
            backup: Default::default(),
        };
        for job in jobs.list() {
            if job.state == "interrupted" {
                if let Some(j) = jobs.get(job.id) {
                    jobs.record(&j);
                }
            }
        }
        Ok(jobs)
    }

    /// Writes `job`'s record (when the jobs are stored). A record that cannot be written (a
    /// full disk) is logged: the job goes on, and is only missing after a restart.
    fn record(&self, job: &Job) {
        let Some(store) = &self.store else { return };
        let bytes = serde_json::to_vec(&job.view()).expect("a job view serialises");
        if let Err(e) = store.put_job(job.id, &bytes) {
            tracing::warn!(job = job.id, error = %e, "could not record the model job");
        }
    }

    /// Every job kept, newest first.
    fn list(&self) -> Vec<JobView> {
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.jobs.values().rev().map(|j| j.view()).collect()
    }

    fn finish(&self, job: &Job, outcome: Outcome) {
        *job.progress.phase.lock().unwrap_or_else(|p| p.into_inner()) = "done";
        *job.outcome.lock().unwrap_or_else(|p| p.into_inner()) = outcome;
        self.record(job);
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if inner.running == Some(job.id) {
            inner.running = None;
        }
    }

    /// The backup's slot, unless a backup runs.
    pub fn backup_slot(self: &Arc<Self>) -> Option<super::backup::Slot> {
        self.backup
            .compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .ok()
            .map(|_| super::backup::Slot(self.clone()))
    }

    pub(super) fn end_backup(&self) {
        self.backup.store(false, Ordering::Release);
    }

    fn get(&self, id: u64) -> Option<Arc<Job>> {
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.jobs.get(&id).cloned()
    }
}

/// `POST /v1/model/retrain` body (all optional): how the new model is trained. Unset values
/// keep the served model's tolerance and dimension and [`crate::model::TrainConfig`]'s
/// defaults.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RetrainBody {
    /// ε of the new model, mm (0.5 to 1000).
    pub tolerance_mm: Option<f64>,
    /// `d` of the new model's leaves (1 to 64).
    pub dim: Option<usize>,
    /// Smallest leaf a split may leave, frames (2 to 100 000).
    pub min_leaf_frames: Option<usize>,
    /// Train on at most this many takes (a seeded sample); every take is re-encoded.
    pub sample_takes: Option<usize>,
    /// Train on takes of at most this many frames in all (default and most:
    /// [`retrain::MAX_TRAINING_FRAMES`]).
    pub max_training_frames: Option<usize>,
    /// Seed of the tree's 2-means and of the take sample.
    pub seed: Option<u64>,
}

/// Bounds on a retrain's parameters (422 outside them).
const TOLERANCE_MM: std::ops::RangeInclusive<f64> = 0.5..=1000.0;
const DIM: std::ops::RangeInclusive<usize> = 1..=64;
const MIN_LEAF_FRAMES: std::ops::RangeInclusive<usize> = 2..=100_000;

impl RetrainBody {
    /// The options of a retrain of a body whose served model is `base` (its tolerance and
    /// dimension kept unless the request sets them); `None` for a body's first model (the
    /// training defaults).
    fn options(
        &self,
        base: Option<&crate::model::Model>,
        import: &crate::import::ImportOptions,
    ) -> Result<RetrainOptions, ApiError> {
        let mut train = crate::model::TrainConfig::default();
        if let Some(m) = base {
            train.tree.tolerance_mm = m.params.tolerance_mm;
            train.tree.dim = m.tree.dim;
        }
        let bad = |what: &str, range: String| {
            ApiError::unprocessable(
                "invalid_parameter",
                format!("{what}: must be within {range}"),
            )
        };
        if let Some(t) = self.tolerance_mm {
            if !(t.is_finite() && TOLERANCE_MM.contains(&t)) {
                return Err(bad("tolerance_mm", format!("{TOLERANCE_MM:?} mm")));
            }
            train.tree.tolerance_mm = t;
        }
        if let Some(d) = self.dim {
            if !DIM.contains(&d) {
                return Err(bad("dim", format!("{DIM:?}")));
            }
            train.tree.dim = d;
        }
        if let Some(m) = self.min_leaf_frames {
            if !MIN_LEAF_FRAMES.contains(&m) {
                return Err(bad("min_leaf_frames", format!("{MIN_LEAF_FRAMES:?}")));
            }
            train.tree.min_leaf_frames = m;
        }
        if let Some(s) = self.seed {
            train.tree.seed = s;
        }
        if self.sample_takes == Some(0) {
            return Err(bad("sample_takes", "1 and up".into()));
        }
        let max_frames = self
            .max_training_frames
            .unwrap_or(retrain::MAX_TRAINING_FRAMES);
        if !(1..=retrain::MAX_TRAINING_FRAMES).contains(&max_frames) {
            return Err(bad(
                "max_training_frames",
                format!("1..={}", retrain::MAX_TRAINING_FRAMES),
            ));
        }
        Ok(RetrainOptions {
            train,
            sample_takes: self.sample_takes,
            max_training_frames: max_frames,
            import: import.clone(),
        })
    }
}

/// Takes a body must hold before a retrain trains it: the cross-validation that picks the leaf
/// maps' shrinkage holds out whole takes, so it needs two at least (with one, the maps could
/// not be checked on motion they were not fitted to, and the model would know one take's
/// poses).
pub const MIN_TAKES_TO_TRAIN: usize = 2;

/// `?body=` of retrain and rollback.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobQuery {
    /// Only this body (default: every body; a rollback, the first).
    pub body: Option<String>,
}

/// A body a job builds a generation of.
#[derive(Clone)]
enum Target {
    /// A body with a model: the new generation replaces the served one.
    Bound(Arc<super::served::Body>),
    /// A body without one: its first generation binds its store and makes it a body with a
    /// model.
    Waiting(Arc<super::served::Waiting>),
}

impl Target {
    fn name(&self) -> &str {
        match self {
            Target::Bound(b) => &b.name,
            Target::Waiting(w) => &w.name,
        }
    }

    fn store(&self) -> crate::store::Store {
        match self {
            Target::Bound(b) => b.served.get().store().clone(),
            Target::Waiting(w) => w.store.clone(),
        }
    }
}

/// A body's build, run on the job's thread.
type Build = Box<dyn FnOnce(&Progress) -> Result<retrain::Built, RetrainError> + Send>;

/// One body's part of a job: its build, then its switch.
type Step = (Target, Build);

/// A body a retrain left alone, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    /// The body.
    pub body: String,
    /// Why it was not trained.
    pub reason: String,
}

/// `POST /v1/model/retrain[?body=]`: 202 with the job, which trains every body holding at
/// least [`MIN_TAKES_TO_TRAIN`] takes (or the one named), one after the other; 409 while a job
/// runs; 409 `too_few_takes` when no body (or not the one named) has enough.
pub async fn retrain(
    State(state): State<AppState>,
    Query(jq): Query<JobQuery>,
    body: axum::body::Bytes,
) -> Result<(StatusCode, Json<JobView>), ApiError> {
    let body: RetrainBody = if body.iter().all(u8::is_ascii_whitespace) {
        RetrainBody::default()
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| ApiError::bad_request(format!("retrain body: {e}")))?
    };
    let targets: Vec<Target> = match &jq.body {
        Some(name) => match state.bodies.named(name) {
            Ok(b) => vec![Target::Bound(b)],
            Err(super::served::NoBody::Untrained { .. }) => state
                .bodies
                .waiting()
                .into_iter()
                .filter(|w| &w.name == name)
                .map(Target::Waiting)
                .collect(),
            Err(e) => return Err(e.into()),
        },
        None => {
            let mut t: Vec<Target> = state.bodies.all().into_iter().map(Target::Bound).collect();
            t.extend(state.bodies.waiting().into_iter().map(Target::Waiting));
            t
        }
    };
    let several = state.bodies.all().len() + state.bodies.waiting().len() > 1;
    let mut steps: Vec<Step> = Vec::new();
    let mut skipped = Vec::new();
    for b in targets {
        let opts = match &b {
            Target::Bound(bound) => body.options(Some(&bound.served.get().model), &bound.import)?,
            Target::Waiting(w) => body.options(None, &w.import)?,
        };
        let store = b.store();
        let held = store.takes()?.len();
        if held < MIN_TAKES_TO_TRAIN {
            let reason = format!(
                "holds {held} take(s); a retrain needs at least {MIN_TAKES_TO_TRAIN} (the cross-validation that fits the model holds out whole takes)"
            );
            if jq.body.is_some() || !several {
                return Err(ApiError::new(
                    StatusCode::CONFLICT,
                    if held == 0 {
                        "empty_store"
                    } else {
                        "too_few_takes"
                    },
                    format!(
                        "body {:?} {reason}: upload more of its takes first",
                        b.name()
                    ),
                ));
            }
            skipped.push(Skipped {
                body: b.name().to_string(),
                reason,
            });
            continue;
        }
        let build: Build = match &b {
            Target::Bound(_) => Box::new(move |progress: &Progress| {
                retrain::build(&store, &opts, &super::body::read_json_original, progress)
            }),
            Target::Waiting(w) => {
                let name = w.name.clone();
                Box::new(move |progress: &Progress| {
                    retrain::build_first(
                        &store,
                        &name,
                        &opts,
                        &super::body::read_json_original,
                        progress,
                    )
                })
            }
        };
        steps.push((b, build));
    }
    if steps.is_empty() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "too_few_takes",
            format!(
                "no body holds enough takes to retrain: {}",
                skipped
                    .iter()
                    .map(|s| format!("{} {}", s.body, s.reason))
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        ));
    }
    let job = state.jobs.start("retrain")?;
    run(state, job.clone(), steps, skipped);
    Ok((StatusCode::ACCEPTED, Json(job.view())))
}

/// `POST /v1/model/rollback[?body=]` (default: the first body): 202 with the job; 409
/// `no_previous_generation` when none is kept.
pub async fn rollback(
    State(state): State<AppState>,
    Query(jq): Query<JobQuery>,
) -> Result<(StatusCode, Json<JobView>), ApiError> {
    let b = state.bodies.chosen(jq.body.as_deref())?.clone();
    let store = b.served.get().store().clone();
    if store.generations().previous.is_none() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "no_previous_generation",
            format!(
                "no model generation of body {:?} is kept from before a retrain: nothing to roll back to",
                b.name
            ),
        ));
    }
    let job = state.jobs.start("rollback")?;
    let steps: Vec<Step> = vec![(
        Target::Bound(b),
        Box::new(move |progress: &Progress| {
            retrain::rollback(&store, &super::body::read_json_original, progress)
        }),
    )];
    run(state, job.clone(), steps, Vec::new());
    Ok((StatusCode::ACCEPTED, Json(job.view())))
}

/// A job's result: each body's report (old against new generation), and the bodies left alone.
#[derive(Serialize)]
struct JobResult {
    bodies: Vec<serde_json::Value>,
    skipped: Vec<Skipped>,
}

/// `GET /v1/jobs/{id}`.
pub async fn get_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let n: u64 = id
        .parse()
        .map_err(|_| ApiError::bad_request(format!("job id {id:?} is not a number")))?;
    state.jobs.get(n).map(|j| Json(j.view())).ok_or_else(|| {
        ApiError::not_found(format!(
            "no job {n}: the newest {MAX_JOBS} jobs are kept (GET /v1/jobs lists them)"
        ))
    })
}

/// `GET /v1/jobs`: the newest [`MAX_JOBS`] jobs, newest first, running or not.
pub async fn list_jobs(State(state): State<AppState>) -> Json<JobList> {
    Json(JobList {
        jobs: state.jobs.list(),
    })
}

/// Runs each step's build on a thread of its own, then switches its body to what it built under
/// the write lock, body after body; the first failure ends the job (bodies switched before it
/// stay switched, and the message says which).
fn run(state: AppState, job: Arc<Job>, steps: Vec<Step>, skipped: Vec<Skipped>) {
    std::thread::Builder::new()
        .name(format!("mocapdb-job-{}", job.id))
        .spawn(move || {
            let threads = (std::thread::available_parallelism().map_or(1, |n| n.get()) / 2).max(1);
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
            let mut reports = Vec::new();
            let mut failed = None;
            match pool {
                Ok(pool) => {
                    for (body, build) in steps {
                        let progress = &job.progress;
                        progress.done.store(0, Ordering::Relaxed);
                        progress.total.store(0, Ordering::Relaxed);
                        let r = pool.install(|| switch(&state, &body, build(progress), progress));
                        match r {
                            Ok(mut report) => {
                                if let Some(o) = report.as_object_mut() {
                                    o.insert("body".into(), body.name().into());
                                }
                                reports.push(report);
                            }
                            Err(e) => {
                                failed = Some((body.name().to_string(), e));
                                break;
                            }
                        }
                    }
                }
                Err(e) => {
                    failed = Some((
                        String::new(),
                        RetrainError::Take {
                            id: 0,
                            name: String::new(),
                            reason: format!("no worker pool: {e}"),
                        },
                    ))
                }
            }
            let outcome = match failed {
                None => Outcome::Succeeded(
                    serde_json::to_value(JobResult {
                        bodies: reports,
                        skipped,
                    })
                    .expect("reports serialise"),
                ),
                Some((body, e)) => {
                    tracing::error!(job = job.id, body = %body, error = %e, "model job failed");
                    let done: Vec<String> = reports
                        .iter()
                        .filter_map(|r| r["body"].as_str().map(String::from))
                        .collect();
                    let before = if done.is_empty() {
                        String::new()
                    } else {
                        format!(" (switched before it: {})", done.join(", "))
                    };
                    Outcome::Failed {
                        code: match e {
                            RetrainError::Empty => "empty_store",
                            RetrainError::NoPrevious => "no_previous_generation",
                            RetrainError::Running(_) => "job_running",
                            RetrainError::Take { .. } => "take_unreadable",
                            RetrainError::TooLarge { .. } => "over_training_budget",
                            RetrainError::Store(
                                crate::store::StoreError::Full { .. }
                                | crate::store::StoreError::Unwritable(_),
                            ) => "insufficient_storage",
                            _ => "internal",
                        }
                        .into(),
                        message: if body.is_empty() {
                            e.to_string()
                        } else {
                            format!("body {body}: {e}{before}")
                        },
                    }
                }
            };
            state.jobs.finish(&job, outcome);
        })
        .expect("spawning a job thread");
}

fn switch(
    state: &AppState,
    body: &Target,
    built: Result<retrain::Built, RetrainError>,
    progress: &Progress,
) -> Result<serde_json::Value, RetrainError> {
    let built = built?;
    let store = body.store();
    *progress.phase.lock().unwrap_or_else(|p| p.into_inner()) = "switching";
    // A backup's cut is the generations served when it began: the switch waits for it, before
    // uploads are held back (they need not wait for a backup).
    let _no_backup = store.exclude_backups();
    // Uploads wait from here to the swap, so none is prepared with the old model and
    // committed after the switch (the store would refuse it: StaleGeneration).
    let _writes = state.writes.lock().unwrap_or_else(|p| p.into_inner());
    let generation = built.generation();
    let (index, report) = match built.switch(&store) {
        Ok(x) => x,
        Err(e) => {
            store.abandon_generation(generation)?;
            return Err(e);
        }
    };
    index.preload()?;
    match body {
        Target::Bound(b) => {
            b.served.swap(index);
        }
        Target::Waiting(w) => {
            state.bodies.promote(&w.name, index);
            tracing::info!(body = %w.name, "a body's first model: its takes are searched and estimated from now on");
        }
    }
    tracing::info!(
        generation = report.new_generation,
        fingerprint = %report.new_fingerprint,
        leaves = report.new_leaves,
        seconds = report.seconds,
        "switched model generation"
    );
    Ok(serde_json::to_value(&report).expect("reports serialise"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_job_runs_at_a_time_and_only_the_last_jobs_are_kept() {
        let jobs = Jobs::default();
        let first = jobs.start("retrain").unwrap();
        let busy = jobs
            .start("rollback")
            .err()
            .expect("a second job is refused");
        assert_eq!(
            (busy.status, busy.code),
            (StatusCode::CONFLICT, "job_running")
        );
        assert!(busy.message.contains("job 1"), "{}", busy.message);
        assert_eq!(
            (first.view().state, first.view().phase),
            ("running", "training")
        );
        jobs.finish(&first, Outcome::Succeeded(serde_json::json!({"ok": true})));
        let v = jobs.get(1).unwrap().view();
        assert_eq!((v.state, v.phase), ("succeeded", "done"));
        assert_eq!(v.result, Some(serde_json::json!({"ok": true})));
        // Finished, the next may start; ids never repeat, and at most MAX_JOBS are remembered.
        for _ in 0..MAX_JOBS + 5 {
            let j = jobs.start("retrain").unwrap();
            jobs.finish(
                &j,
                Outcome::Failed {
                    code: "internal".into(),
                    message: "x".into(),
                },
            );
        }
        assert!(jobs.get(1).is_none(), "the oldest are forgotten");
        let last = (MAX_JOBS + 6) as u64;
        assert_eq!(jobs.get(last).unwrap().view().state, "failed");
        assert_eq!(jobs.inner.lock().unwrap().jobs.len(), MAX_JOBS);
    }

    #[test]
    fn jobs_are_recorded_and_one_a_restart_cut_short_is_interrupted() {
        let dir = tempfile::tempdir().unwrap();
        let store = crate::store::Store::open(dir.path(), true).unwrap();
        let jobs = Jobs::stored(store.clone()).unwrap();
        let done = jobs.start("retrain").unwrap();
        jobs.finish(&done, Outcome::Succeeded(serde_json::json!({"ok": true})));
        // Never finished: the service stops while it runs.
        let _cut = jobs.start("rollback").unwrap();
        drop(jobs);
        let again = Jobs::stored(store.clone()).unwrap();
        let v = again.get(1).unwrap().view();
        assert_eq!((v.state, v.kind.as_str()), ("succeeded", "retrain"));
        assert_eq!(v.result, Some(serde_json::json!({"ok": true})));
        let v = again.get(2).unwrap().view();
        assert_eq!((v.state, v.phase), ("interrupted", "done"));
        assert_eq!(v.error.unwrap().code, "interrupted");
        // Nothing runs now: a retrain starts again, with the next id.
        let next = again.start("retrain").unwrap();
        assert_eq!(next.id, 3);
        again.finish(&next, Outcome::Succeeded(serde_json::Value::Null));
        drop(again);
        let third = Jobs::stored(store.clone()).unwrap();
        let listed: Vec<(u64, &str)> = third.list().iter().map(|v| (v.id, v.state)).collect();
        assert_eq!(
            listed,
            [(3, "succeeded"), (2, "interrupted"), (1, "succeeded")]
        );
        // Bounded: the store keeps the newest MAX_JOBS records.
        for _ in 0..MAX_JOBS + 5 {
            let j = third.start("retrain").unwrap();
            third.finish(&j, Outcome::Interrupted);
        }
        assert_eq!(store.jobs().unwrap().len(), MAX_JOBS);
        let oldest = store.jobs().unwrap()[0].0;
        assert_eq!(oldest, (MAX_JOBS + 8 - MAX_JOBS + 1) as u64);
        // One backup at a time.
        let jobs = Arc::new(Jobs::default());
        let slot = jobs.backup_slot().expect("free");
        assert!(
            jobs.backup_slot().is_none(),
            "a second backup waits for none: refused"
        );
        drop(slot);
        assert!(jobs.backup_slot().is_some());
    }
}
