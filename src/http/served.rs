//! The generation being served: [`Served`] holds one [`Live`] (a store opened at one model
//! generation, with what the model endpoints derive from that model) and swaps it whole when a
//! retrain switches generations.
//!
//! A handler takes its [`Live`] once, at its start (`let index = state.index.get();`), and uses
//! that one throughout: a request that began before a switch answers from the old generation
//! whole (model, signatures, frames), and one that begins after it from the new.

use super::model::ModelDerived;
use crate::search::Index;
use std::ops::Deref;
use std::sync::{Arc, RwLock};

/// One generation's index and the model-derived values computed on first use.
pub struct Live {
    /// The generation's index (store, model, configuration).
    pub index: Index,
    /// Values derived from the model, computed on first use.
    pub derived: ModelDerived,
}

impl Live {
    /// `index` with nothing derived yet.
    pub fn new(index: Index) -> Live {
        Live {
            index,
            derived: ModelDerived::default(),
        }
    }
}

impl Deref for Live {
    type Target = Index;
    fn deref(&self) -> &Index {
        &self.index
    }
}

/// The [`Live`] generation, replaced whole by [`Served::swap`].
pub struct Served {
    current: RwLock<Arc<Live>>,
}

impl Served {
    /// Serving `index`'s generation.
    pub fn new(index: Index) -> Served {
        Served {
            current: RwLock::new(Arc::new(Live::new(index))),
        }
    }

    /// The generation serving now; keep it for the whole request.
    pub fn get(&self) -> Arc<Live> {
        self.current
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Serves `index` from now on; requests holding the old one finish with it.
    pub fn swap(&self, index: Index) -> Arc<Live> {
        let next = Arc::new(Live::new(index));
        let mut cur = self.current.write().unwrap_or_else(|p| p.into_inner());
        std::mem::replace(&mut *cur, next)
    }
}

/// One body of the library: what a model is trained on (a marker set, or the canonical
/// humanoid), named by its model's profile (`cmu-41`, `canonical-humanoid`, `plug-in-gait`, a
/// profile file's `name`). Each body has a store and a model of its own; take ids are one space
/// across bodies (the stores share one allocator), and so are take names.
pub struct Body {
    /// The body's name: its model's `profile.name`.
    pub name: String,
    /// The generation of the body's store being served.
    pub served: Arc<Served>,
    /// How the body's uploads are read unless a request says otherwise.
    pub import: Arc<crate::import::ImportOptions>,
}

impl Body {
    /// The body serving `index` (named by its model's profile), reading uploads with `import`.
    pub fn new(served: Arc<Served>, import: crate::import::ImportOptions) -> Body {
        let name = served.get().model.profile.name.clone();
        Body {
            name,
            served,
            import: Arc::new(import),
        }
    }
}

/// A body whose takes are stored but which has no model yet: an upload of a marker set (or
/// skeleton) the service holds no model of. Its store is unbound ([`crate::store::Store::put_take_unbound`]):
/// it keeps each take's record, import, attributes and original, and answers what needs no
/// model (listing, frames read from the originals, originals, tags, deletes); its first retrain
/// trains a model on the originals, binds the store and makes it a [`Body`].
pub struct Waiting {
    /// The body's name: the profile its takes' labels are detected as.
    pub name: String,
    /// Markers or joints.
    pub kind: crate::profile::ProfileKind,
    /// Its store, unbound.
    pub store: crate::store::Store,
    /// How its uploads are read.
    pub import: Arc<crate::import::ImportOptions>,
}

/// Where a body's store is, with or without a model.
#[derive(Clone)]
pub enum Holder {
    /// A body with a model, at the generation served when it was asked.
    Bound(Arc<Body>, Arc<Live>),
    /// A body without a model yet.
    Waiting(Arc<Waiting>),
}

impl Holder {
    /// The body's store.
    pub fn store(&self) -> &crate::store::Store {
        match self {
            Holder::Bound(_, live) => live.store(),
            Holder::Waiting(w) => &w.store,
        }
    }

    /// The body's name.
    pub fn body(&self) -> &str {
        match self {
            Holder::Bound(b, _) => &b.name,
            Holder::Waiting(w) => &w.name,
        }
    }
}

/// Most bodies a service holds (with a model or waiting for one). Bodies are made by the
/// profiles uploads are detected as (built-in ones and those of the configuration), so a
/// real library has a handful; this bounds the stores (and folders) uploads can make.
pub const MAX_BODIES: usize = 16;

/// The bodies a service holds, the first (the one at `store.path`) answering requests that
/// name none and carry no frames to tell by. Bodies without a model join as uploads name them
/// and become bodies with one at their first retrain ([`Bodies::promote`]).
pub struct Bodies {
    primary: Arc<Body>,
    list: RwLock<Vec<Arc<Body>>>,
    waiting: RwLock<Vec<Arc<Waiting>>>,
    /// Where a new body's store is made (`<store.path>.bodies`) and the id allocator the
    /// stores share; `None`: no body is made at run time (tests, embedded use).
    places: Option<Places>,
    /// The profiles of the last few label sets frames came with ([`Bodies::of_frame_labels`]).
    detected: ProfileCache,
}

/// The profile name ([`crate::profile::BodyProfile::detect`], `None` when none reads them) of
/// the last [`ProfileCache::ENTRIES`] label sets asked, most recent first. Detection is a pure
/// function of the labels, so nothing invalidates an entry; a client sends the same labels with
/// every request of a take, and detecting them was about 2% of the server's CPU on binary
/// estimate requests (BENCHMARKS "Held at the unheld speed", third pass).
#[derive(Default)]
struct ProfileCache(std::sync::Mutex<std::collections::VecDeque<(Vec<String>, Option<String>)>>);

impl ProfileCache {
    /// Label sets remembered (a handful of bodies, a few clients' rigs).
    const ENTRIES: usize = 8;

    /// The profile name `labels` read as, detected once per label set while it stays among the
    /// last [`Self::ENTRIES`].
    fn name_of(&self, labels: &[String]) -> Option<String> {
        let lock = || self.0.lock().unwrap_or_else(|p| p.into_inner());
        {
            let mut q = lock();
            if let Some(i) = q.iter().position(|(l, _)| l.as_slice() == labels) {
                let hit = q.remove(i).expect("a position found");
                let name = hit.1.clone();
                q.push_front(hit);
                return name;
            }
        }
        let name = crate::profile::BodyProfile::detect(labels)
            .ok()
            .map(|p| p.name);
        let mut q = lock();
        // Another request may have detected the same labels meanwhile: one entry each.
        if !q.iter().any(|(l, _)| l.as_slice() == labels) {
            q.push_front((labels.to_vec(), name.clone()));
            q.truncate(Self::ENTRIES);
        }
        name
    }
}

/// Where a service makes the stores of new bodies.
pub struct Places {
    /// `<store.path>.bodies`.
    pub dir: std::path::PathBuf,
    /// The stores' shared take-id allocator.
    pub ids: Arc<crate::store::IdAllocator>,
    /// How a new body's uploads are read.
    pub import: crate::import::ImportOptions,
}

/// A body, and its generation served when it was asked.
pub type Found = (Arc<Body>, Arc<Live>);

/// Why no body answers.
#[derive(Debug)]
pub enum NoBody {
    /// `?body=` names none of the service's bodies.
    Unknown {
        /// The name asked for.
        asked: String,
        /// The bodies held, comma-separated.
        held: String,
    },
    /// The body holds takes but no model yet.
    Untrained {
        /// The body.
        body: String,
        /// Takes it holds.
        takes: usize,
    },
}

/// The file naming the body of a folder under `<store.path>.bodies/` that an upload made
/// (JSON: `name`, `kind`); folder names are the names made safe ([`folder_name`]).
pub const BODY_FILE: &str = "body.json";

#[derive(serde::Serialize, serde::Deserialize)]
struct BodyFile {
    name: String,
    kind: crate::profile::ProfileKind,
}

/// Writes a [`BODY_FILE`], durably (the file, then its folder).
fn write_body_file(
    path: &std::path::Path,
    name: &str,
    kind: crate::profile::ProfileKind,
) -> std::io::Result<()> {
    use std::io::Write;
    let bytes = serde_json::to_vec(&BodyFile {
        name: name.to_string(),
        kind,
    })
    .expect("body files serialise");
    let mut f = std::fs::File::create(path)?;
    f.write_all(&bytes)?;
    f.sync_all()?;
    if let Some(dir) = path.parent() {
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
}

/// The body a [`BODY_FILE`] names, and its kind.
pub fn read_body_file(
    path: &std::path::Path,
) -> Result<(String, crate::profile::ProfileKind), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let b: BodyFile = serde_json::from_slice(&bytes)
        .map_err(|e| format!("{}: not a body file: {e}", path.display()))?;
    Ok((b.name, b.kind))
}

/// The folder of a body's store: `[A-Za-z0-9._-]` of its name kept, anything else `_`.
pub fn folder_name(body: &str) -> String {
    body.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl Bodies {
    /// `list`, the first the default; names must differ.
    pub fn new(list: Vec<Arc<Body>>) -> Bodies {
        assert!(!list.is_empty(), "a service holds at least one body");
        Bodies {
            primary: list[0].clone(),
            list: RwLock::new(list),
            waiting: RwLock::default(),
            places: None,
            detected: ProfileCache::default(),
        }
    }

    /// With the bodies that wait for a model (opened at start) and where new ones go.
    pub fn with_waiting(mut self, waiting: Vec<Waiting>, places: Places) -> Bodies {
        self.waiting = RwLock::new(waiting.into_iter().map(Arc::new).collect());
        self.places = Some(places);
        self
    }

    /// One body.
    pub fn one(body: Body) -> Bodies {
        Bodies::new(vec![Arc::new(body)])
    }

    /// The default body (the one at `store.path`).
    pub fn primary(&self) -> &Arc<Body> {
        &self.primary
    }

    /// Every body with a model, the default first.
    pub fn all(&self) -> Vec<Arc<Body>> {
        self.list.read().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Every body without a model yet.
    pub fn waiting(&self) -> Vec<Arc<Waiting>> {
        self.waiting
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The names, comma-separated, for messages (those without a model marked so).
    pub fn names(&self) -> String {
        let mut names: Vec<String> = self.all().iter().map(|b| b.name.clone()).collect();
        names.extend(
            self.waiting()
                .iter()
                .map(|w| format!("{} (no model yet)", w.name)),
        );
        names.join(", ")
    }

    /// The body with a model named `name`; [`NoBody::Untrained`] for one without.
    pub fn named(&self, name: &str) -> Result<Arc<Body>, NoBody> {
        if let Some(b) = self.all().into_iter().find(|b| b.name == name) {
            return Ok(b);
        }
        if let Some(w) = self.waiting().into_iter().find(|w| w.name == name) {
            return Err(NoBody::Untrained {
                body: w.name.clone(),
                takes: w.store.takes().map_or(0, |t| t.len()),
            });
        }
        Err(NoBody::Unknown {
            asked: name.to_string(),
            held: self.names(),
        })
    }

    /// The body `?body=` names, else the default.
    pub fn chosen(&self, name: Option<&str>) -> Result<Arc<Body>, NoBody> {
        match name {
            Some(n) => self.named(n),
            None => Ok(self.primary.clone()),
        }
    }

    /// The stores of `?body=` (with a model or not), else of every body.
    pub fn holders(&self, name: Option<&str>) -> Result<Vec<Holder>, NoBody> {
        let mut out: Vec<Holder> = self
            .all()
            .into_iter()
            .map(|b| {
                let live = b.served.get();
                Holder::Bound(b, live)
            })
            .collect();
        out.extend(self.waiting().into_iter().map(Holder::Waiting));
        match name {
            None => Ok(out),
            Some(n) => match out.into_iter().find(|h| h.body() == n) {
                Some(h) => Ok(vec![h]),
                None => Err(NoBody::Unknown {
                    asked: n.to_string(),
                    held: self.names(),
                }),
            },
        }
    }

    /// The body holding take `id`, with its served generation (taken once: use it for the
    /// whole request).
    pub fn of_take(
        &self,
        id: crate::store::TakeId,
    ) -> Result<Option<Found>, crate::store::StoreError> {
        for b in self.all() {
            let live = b.served.get();
            if live.store().take(id)?.is_some() {
                return Ok(Some((b, live)));
            }
        }
        Ok(None)
    }

    /// The store holding take `id`, with a model or not; `None` when no body holds it.
    pub fn holder_of_take(
        &self,
        id: crate::store::TakeId,
    ) -> Result<Option<Holder>, crate::store::StoreError> {
        if let Some((b, live)) = self.of_take(id)? {
            return Ok(Some(Holder::Bound(b, live)));
        }
        for w in self.waiting() {
            if w.store.take(id)?.is_some() {
                return Ok(Some(Holder::Waiting(w)));
            }
        }
        Ok(None)
    }

    /// The served generation of the body holding take `id`, else the default body's (whose
    /// store then answers that it holds no such take); [`NoBody::Untrained`] when the take's
    /// body has no model yet.
    pub fn live_for_take(&self, id: crate::store::TakeId) -> Result<Arc<Live>, TakeBody> {
        match self.holder_of_take(id)? {
            Some(Holder::Bound(_, live)) => Ok(live),
            Some(Holder::Waiting(w)) => Err(TakeBody::Untrained(NoBody::Untrained {
                body: w.name.clone(),
                takes: w.store.takes()?.len(),
            })),
            None => Ok(self.primary.served.get()),
        }
    }

    /// A body without a model named `name` (uploads detected as a profile no body holds),
    /// made when there is none and `kind` is given: its store at
    /// `<store.path>.bodies/<name>/store`, sharing the take ids. `None` when there is none and
    /// none is made: no `kind`, bodies are not made at run time here, or [`MAX_BODIES`] are
    /// held.
    pub fn waiting_for(
        &self,
        name: &str,
        kind: Option<crate::profile::ProfileKind>,
    ) -> Result<Option<Arc<Waiting>>, crate::store::StoreError> {
        let find = |list: &[Arc<Waiting>]| list.iter().find(|w| w.name == name).cloned();
        if let Some(w) = find(&self.waiting()) {
            return Ok(Some(w));
        }
        let (Some(places), Some(kind)) = (&self.places, kind) else {
            return Ok(None);
        };
        let mut waiting = self.waiting.write().unwrap_or_else(|p| p.into_inner());
        // Another upload may have made it meanwhile.
        if let Some(w) = find(&waiting) {
            return Ok(Some(w));
        }
        if self.all().len() + waiting.len() >= MAX_BODIES {
            return Ok(None);
        }
        let folder = places.dir.join(folder_name(name));
        let dir = folder.join("store");
        std::fs::create_dir_all(&dir)
            .and_then(|()| write_body_file(&folder.join(BODY_FILE), name, kind))
            .map_err(|e| {
                crate::store::StoreError::Corrupt(format!("making {}: {e}", dir.display()))
            })?;
        let mut store = crate::store::Store::open(&dir, true)?;
        store.share_ids(&places.ids);
        let w = Arc::new(Waiting {
            name: name.to_string(),
            kind,
            store,
            import: Arc::new(places.import.clone()),
        });
        tracing::info!(body = %name, store = %dir.display(), "a body without a model yet: keeping its takes until its first retrain");
        waiting.push(w.clone());
        Ok(Some(w))
    }

    /// Makes the waiting body `name` a body with a model, serving `index` (its store, just
    /// bound by its first retrain's switch).
    pub fn promote(&self, name: &str, index: crate::search::Index) -> Arc<Body> {
        let mut waiting = self.waiting.write().unwrap_or_else(|p| p.into_inner());
        let import = match waiting.iter().position(|w| w.name == name) {
            Some(i) => (*waiting.remove(i).import).clone(),
            None => self
                .places
                .as_ref()
                .map(|p| p.import.clone())
                .unwrap_or_default(),
        };
        let body = Arc::new(Body::new(Arc::new(Served::new(index)), import));
        self.list
            .write()
            .unwrap_or_else(|p| p.into_inner())
            .push(body.clone());
        body
    }

    /// The body a set of labels belongs to: the one whose profile the labels are detected as
    /// (`profile::BodyProfile::detect`), else the only one whose model's labels are all among
    /// them. `Err` with what was seen when none or several fit.
    pub fn of_labels(&self, labels: &[String]) -> Result<Arc<Body>, BodyMismatch> {
        let held = self.names();
        let list = self.all();
        if let Ok(p) = crate::profile::BodyProfile::detect(labels) {
            if let Some(b) = list.iter().find(|b| b.name == p.name) {
                return Ok(b.clone());
            }
        }
        let has = |l: &String| labels.iter().any(|x| x == l);
        let fits: Vec<&Arc<Body>> = list
            .iter()
            .filter(|b| b.served.get().model.labels.iter().all(has))
            .collect();
        match fits.as_slice() {
            [one] => Ok((*one).clone()),
            [] => {
                // A few points short (a rig without toes): the nearest body, when it could
                // estimate them (its root points are there; `ingest::complete_lacking`).
                let near = self.nearest(labels).and_then(|(name, _)| {
                    let b = list.iter().find(|b| b.name == name)?;
                    let m = &b.served.get().model;
                    let lacking = m.labels.iter().filter(|l| !has(l)).count();
                    let roots_there = m.root.points().iter().all(|&i| has(&m.labels[i]));
                    let most = (m.labels.len() as f64 * crate::ingest::MAX_ESTIMATED_FRACTION)
                        .floor() as usize;
                    (roots_there && lacking <= most).then(|| b.clone())
                });
                match near {
                    Some(b) => Ok(b),
                    None => Err(BodyMismatch::None {
                        detected: crate::profile::BodyProfile::detect(labels)
                            .ok()
                            .map(|p| p.name),
                        labels: crate::profile::shown(labels),
                        held,
                        nearest: self.nearest(labels),
                    }),
                }
            }
            many => Err(BodyMismatch::Several(
                many.iter().map(|b| b.name.clone()).collect(),
            )),
        }
    }
}

/// Why a request about a take has no generation to answer from.
#[derive(Debug)]
pub enum TakeBody {
    /// The take's body has no model yet.
    Untrained(NoBody),
    /// The store failed.
    Store(crate::store::StoreError),
}

impl From<crate::store::StoreError> for TakeBody {
    fn from(e: crate::store::StoreError) -> Self {
        TakeBody::Store(e)
    }
}

impl Bodies {
    /// The body of JSON frames labelled `labels` (a subset of a model's labels): the one whose
    /// profile they read as, else the first whose model has every label, else the default
    /// (whose answer then names the labels it lacks).
    pub fn of_frame_labels(&self, labels: &[String]) -> Arc<Body> {
        let list = self.all();
        if let Some(name) = self.detected.name_of(labels) {
            if let Some(b) = list.iter().find(|b| b.name == name) {
                return b.clone();
            }
        }
        list.into_iter()
            .find(|b| {
                let m = &b.served.get().model;
                labels.iter().all(|l| m.labels.contains(l))
            })
            .unwrap_or_else(|| self.primary.clone())
    }
}

impl Bodies {
    /// The body whose model has the most of `labels`, and the first of its points they lack.
    fn nearest(&self, labels: &[String]) -> Option<(String, Vec<String>)> {
        let has = |l: &String| labels.iter().any(|x| x == l);
        self.all()
            .iter()
            .map(|b| {
                let m = &b.served.get().model;
                let lacking: Vec<String> = m.labels.iter().filter(|l| !has(l)).cloned().collect();
                (m.labels.len() - lacking.len(), b.name.clone(), lacking)
            })
            .max_by_key(|(n, _, _)| *n)
            .map(|(_, name, lacking)| (name, lacking.into_iter().take(16).collect()))
    }
}

/// Why a set of labels goes to no body.
#[derive(Debug)]
pub enum BodyMismatch {
    /// No body's profile or marker set fits.
    None {
        /// The profile the labels were detected as, when one was.
        detected: Option<String>,
        /// The first labels.
        labels: String,
        /// The bodies held, comma-separated.
        held: String,
        /// The body nearest (the most of its points there) and the first points it lacks.
        nearest: Option<(String, Vec<String>)>,
    },
    /// More than one body's marker set is among the labels.
    Several(Vec<String>),
}

#[cfg(test)]
mod tests {
    use super::ProfileCache;
    use crate::profile::{markers::CMU_MARKERS, skeleton::CANONICAL, BodyProfile};

    fn labels(l: &[&str]) -> Vec<String> {
        l.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_profile_cache_answers_as_detection_does_and_keeps_the_last_few_label_sets() {
        let cache = ProfileCache::default();
        let mut sets = vec![
            labels(&CMU_MARKERS),
            labels(&CANONICAL),
            labels(&["a", "b", "c"]),
        ];
        // Subsets of the marker set: some read as a profile, some not.
        for n in [40, 30, 12, 5] {
            sets.push(labels(&CMU_MARKERS[..n]));
        }
        for n in [20, 10] {
            sets.push(labels(&CANONICAL[..n]));
        }
        let detect = |l: &[String]| BodyProfile::detect(l).ok().map(|p| p.name);
        assert!(sets.iter().any(|l| detect(l).is_some()));
        assert!(sets.iter().any(|l| detect(l).is_none()));
        for round in 0..3 {
            for l in &sets {
                assert_eq!(cache.name_of(l), detect(l), "round {round}, {l:?}");
            }
        }
        let q = cache.0.lock().unwrap();
        assert_eq!(q.len(), ProfileCache::ENTRIES);
        assert_eq!(q[0].0, sets[sets.len() - 1], "the most recent first");
    }
}
