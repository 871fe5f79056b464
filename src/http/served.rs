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

/// The bodies a service holds, the first (the one at `store.path`) answering requests that
/// name none and carry no frames to tell by. Fixed at start.
pub struct Bodies {
    list: Vec<Arc<Body>>,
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
}

impl Bodies {
    /// `list`, the first the default; names must differ.
    pub fn new(list: Vec<Arc<Body>>) -> Bodies {
        assert!(!list.is_empty(), "a service holds at least one body");
        Bodies { list }
    }

    /// One body.
    pub fn one(body: Body) -> Bodies {
        Bodies::new(vec![Arc::new(body)])
    }

    /// The default body (the one at `store.path`).
    pub fn primary(&self) -> &Arc<Body> {
        &self.list[0]
    }

    /// Every body, the default first.
    pub fn all(&self) -> &[Arc<Body>] {
        &self.list
    }

    /// The names, comma-separated, for messages.
    pub fn names(&self) -> String {
        self.list
            .iter()
            .map(|b| b.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The body named `name`.
    pub fn named(&self, name: &str) -> Result<&Arc<Body>, NoBody> {
        self.list
            .iter()
            .find(|b| b.name == name)
            .ok_or_else(|| NoBody::Unknown {
                asked: name.to_string(),
                held: self.names(),
            })
    }

    /// The body `?body=` names, else the default.
    pub fn chosen(&self, name: Option<&str>) -> Result<&Arc<Body>, NoBody> {
        match name {
            Some(n) => self.named(n),
            None => Ok(self.primary()),
        }
    }

    /// The body holding take `id`, with its served generation (taken once: use it for the
    /// whole request).
    pub fn of_take(
        &self,
        id: crate::store::TakeId,
    ) -> Result<Option<Found>, crate::store::StoreError> {
        for b in &self.list {
            let live = b.served.get();
            if live.store().take(id)?.is_some() {
                return Ok(Some((b.clone(), live)));
            }
        }
        Ok(None)
    }

    /// The served generation of the body holding take `id`, else the default body's (whose
    /// store then answers that it holds no such take).
    pub fn live_for_take(
        &self,
        id: crate::store::TakeId,
    ) -> Result<Arc<Live>, crate::store::StoreError> {
        Ok(match self.of_take(id)? {
            Some((_, live)) => live,
            None => self.primary().served.get(),
        })
    }

    /// The body a set of labels belongs to: the one whose profile the labels are detected as
    /// (`profile::BodyProfile::detect`), else the only one whose model's labels are all among
    /// them. `Err` with what was seen when none or several fit.
    pub fn of_labels(&self, labels: &[String]) -> Result<&Arc<Body>, BodyMismatch> {
        let held = self.names();
        if let Ok(p) = crate::profile::BodyProfile::detect(labels) {
            if let Some(b) = self.list.iter().find(|b| b.name == p.name) {
                return Ok(b);
            }
        }
        let has = |l: &String| labels.iter().any(|x| x == l);
        let fits: Vec<&Arc<Body>> = self
            .list
            .iter()
            .filter(|b| b.served.get().model.labels.iter().all(has))
            .collect();
        match fits.as_slice() {
            [one] => Ok(one),
            [] => {
                // A few points short (a rig without toes): the nearest body, when it could
                // estimate them (its root points are there; `ingest::complete_lacking`).
                let near = self.nearest(labels).and_then(|(name, _)| {
                    let b = self.list.iter().find(|b| b.name == name)?;
                    let m = &b.served.get().model;
                    let lacking = m.labels.iter().filter(|l| !has(l)).count();
                    let roots_there = m.root.points().iter().all(|&i| has(&m.labels[i]));
                    let most = (m.labels.len() as f64 * crate::ingest::MAX_ESTIMATED_FRACTION)
                        .floor() as usize;
                    (roots_there && lacking <= most).then_some(b)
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

impl Bodies {
    /// The body of JSON frames labelled `labels` (a subset of a model's labels): the one whose
    /// profile they read as, else the first whose model has every label, else the default
    /// (whose answer then names the labels it lacks).
    pub fn of_frame_labels(&self, labels: &[String]) -> &Arc<Body> {
        if let Ok(p) = crate::profile::BodyProfile::detect(labels) {
            if let Some(b) = self.list.iter().find(|b| b.name == p.name) {
                return b;
            }
        }
        self.list
            .iter()
            .find(|b| {
                let m = &b.served.get().model;
                labels.iter().all(|l| m.labels.contains(l))
            })
            .unwrap_or(self.primary())
    }
}

impl Bodies {
    /// The body whose model has the most of `labels`, and the first of its points they lack.
    fn nearest(&self, labels: &[String]) -> Option<(String, Vec<String>)> {
        let has = |l: &String| labels.iter().any(|x| x == l);
        self.list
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
