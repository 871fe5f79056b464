//! The store's readers: a take's records, its signatures and frames in a generation, the
//! postings of an n-gram, the tag and idempotency lookups, calibrations, and the consistency
//! check and sizes. Every write (and its atomic batch) stays in `mod.rs`.

use super::*;

/// Parts of the store that no committed take owns, and committed takes with parts lacking.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Consistency {
    /// Committed takes checked.
    pub takes: usize,
    /// Postings of the served generation checked.
    pub postings: usize,
    /// Keys of a take id with no `T` record (a partial write would leave these).
    pub orphan_keys: usize,
    /// Frames blobs and originals no take owns (removed at the next open).
    pub orphan_blobs: usize,
    /// Committed takes lacking a signature, a posting or their name entry in the served
    /// generation.
    pub incomplete_takes: Vec<String>,
}

/// Sizes of the parts of a store.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StoreStats {
    /// Committed takes.
    pub takes: usize,
    /// Postings of the served generation.
    pub postings: usize,
    /// Total symbols over all stored signatures of the served generation, per level.
    pub symbols: Vec<(String, usize)>,
    /// Compressed frames of the served generation.
    pub frames_blob_bytes: u64,
    /// Stored originals (as stored: compressed).
    pub original_bytes: u64,
    /// Bytes of the store's files on disk.
    pub disk_bytes: u64,
}

impl StoreStats {
    /// These and `other`'s together (the stores of a service's bodies); symbols per level
    /// added where the level names agree.
    pub fn plus(mut self, other: &StoreStats) -> StoreStats {
        self.takes += other.takes;
        self.postings += other.postings;
        for (level, n) in &other.symbols {
            match self.symbols.iter_mut().find(|(l, _)| l == level) {
                Some((_, m)) => *m += n,
                None => self.symbols.push((level.clone(), *n)),
            }
        }
        self.frames_blob_bytes += other.frames_blob_bytes;
        self.original_bytes += other.original_bytes;
        self.disk_bytes += other.disk_bytes;
        self
    }
}

impl Store {
    /// How generation `gen` came to be (`None` if the store has no record of it).
    pub fn generation_info(&self, gen: Generation) -> Result<Option<GenerationInfo>> {
        self.db
            .get(gen_key(GENERATION, gen))?
            .map(|v| {
                serde_json::from_slice(&v)
                    .map_err(|e| StoreError::Corrupt(format!("generation {gen}: {e}")))
            })
            .transpose()
    }

    /// The served generation's model fingerprint.
    pub fn fingerprint(&self) -> Result<Option<String>> {
        Ok(self
            .db
            .get(KEY_FINGERPRINT)?
            .map(|v| String::from_utf8_lossy(&v).into_owned()))
    }

    /// The index configuration (`None` until the store is bound).
    pub fn config(&self) -> Result<Option<IndexConfig>> {
        self.db
            .get(KEY_CONFIG)?
            .map(|v| decode("config", &v))
            .transpose()
    }

    /// The bytes of the served generation's model file.
    pub fn model_bytes(&self) -> Result<Option<Vec<u8>>> {
        match self.gens().served {
            None => Ok(None),
            Some(gen) => self.model_bytes_of(gen),
        }
    }

    /// The bytes of generation `gen`'s model file.
    pub fn model_bytes_of(&self, gen: Generation) -> Result<Option<Vec<u8>>> {
        Ok(self.model.get(gen.to_be_bytes())?.map(|v| v.to_vec()))
    }

    /// The take's [`TakeAttrs`] (all defaults for a take stored before schema 5, or none).
    pub fn take_attrs(&self, id: TakeId) -> Result<TakeAttrs> {
        match self.db.get(take_key(ATTRS, id))? {
            None => Ok(TakeAttrs::default()),
            Some(v) => serde_json::from_slice(&v)
                .map_err(|e| StoreError::Corrupt(format!("take {id}: attributes: {e}"))),
        }
    }

    /// The live take that carried idempotency key `key`.
    pub fn take_of_idempotency_key(&self, key: &str) -> Result<Option<TakeId>> {
        match self.db.get(idempotency_key(key))? {
            Some(v) if self.take(be_u32(&v))?.is_some() => Ok(Some(be_u32(&v))),
            _ => Ok(None),
        }
    }

    /// Ids of the takes carrying at least one tag, in id order. Reads the tag index (one key
    /// per take and tag), not the takes.
    pub fn tagged_takes(&self) -> Result<Vec<TakeId>> {
        let mut ids = Vec::new();
        for k in self.db.scan_prefix([TAG]).keys() {
            let k = k?;
            // TAG, the tag, 0, the id.
            if k.len() >= 6 && k[k.len() - 5] == 0 {
                ids.push(be_u32(&k[k.len() - 4..]));
            }
        }
        ids.sort_unstable();
        ids.dedup();
        Ok(ids)
    }

    /// Ids of the takes `filter` admits, in id order. Reads the index of the filter's first
    /// tag (or the name index for a prefix alone), so it costs the takes of that tag (or
    /// prefix), not the store.
    pub fn matching_takes(&self, filter: &TakeFilter) -> Result<Vec<TakeId>> {
        let prefix = filter.name_prefix.as_deref().filter(|p| !p.is_empty());
        let mut ids: Vec<TakeId> = match (filter.tags.first(), prefix) {
            (Some(tag), _) => {
                let start = tag_prefix(tag);
                let n = start.len();
                let mut ids = Vec::new();
                for k in self.db.scan_prefix(&start).keys() {
                    let k = k?;
                    if k.len() == n + 4 {
                        ids.push(be_u32(&k[n..]));
                    }
                }
                ids
            }
            (None, Some(p)) => {
                let mut ids = Vec::new();
                for v in self.db.scan_prefix(name_key(p)).values() {
                    ids.push(be_u32(&v?));
                }
                ids.sort_unstable();
                ids
            }
            (None, None) => self
                .db
                .scan_prefix([TAKE])
                .keys()
                .map(|k| k.map(|k| be_u32(&k[1..])))
                .collect::<std::result::Result<_, _>>()?,
        };
        let mut out = Vec::with_capacity(ids.len());
        for id in ids.drain(..) {
            let mut ok = true;
            for t in filter.tags.iter().skip(1) {
                ok &= self.db.get(tag_key(t, id))?.is_some();
            }
            if ok && !filter.tags.is_empty() {
                ok = match (self.take(id)?, prefix) {
                    (None, _) => false,
                    (Some(m), Some(p)) => m.name.starts_with(p),
                    (Some(_), None) => true,
                };
            }
            if ok {
                out.push(id);
            }
        }
        Ok(out)
    }

    /// The take's record (`None` if no such take is committed).
    pub fn take(&self, id: TakeId) -> Result<Option<TakeMeta>> {
        self.db
            .get(take_key(TAKE, id))?
            .map(|v| decode("take", &v))
            .transpose()
    }

    /// The bytes stored with the take at commit (`put_take_unflushed`'s `import`).
    pub fn import_info(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        Ok(self.db.get(take_key(IMPORT, id))?.map(|v| v.to_vec()))
    }

    /// The take's original (as [`NewTake::original`] gave it), if it is stored.
    pub fn original(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        if self.db.get(take_key(TAKE, id))?.is_none() {
            return Ok(None);
        }
        Ok(self.originals.get(id.to_be_bytes())?.map(|v| v.to_vec()))
    }

    /// The id of the committed take named `name`.
    pub fn take_id(&self, name: &str) -> Result<Option<TakeId>> {
        Ok(self.db.get(name_key(name))?.map(|v| be_u32(&v)))
    }

    /// Every committed take, in id order.
    pub fn takes(&self) -> Result<Vec<(TakeId, TakeMeta)>> {
        self.db
            .scan_prefix([TAKE])
            .map(|kv| {
                let (k, v) = kv?;
                Ok((be_u32(&k[1..]), decode("take", &v)?))
            })
            .collect()
    }

    /// The take's signature at `level` in the served generation.
    pub fn signature(&self, id: TakeId, level: Level) -> Result<Option<Signature>> {
        self.signature_in(self.generation()?, id, level)
    }

    /// The take's signature at `level` in generation `gen`.
    pub fn signature_in(
        &self,
        gen: Generation,
        id: TakeId,
        level: Level,
    ) -> Result<Option<Signature>> {
        self.db
            .get(sig_key(gen, id, level))?
            .map(|v| decode::<Vec<Run>>("signature", &v).map(|runs| Signature { runs }))
            .transpose()
    }

    /// The take's compressed frames in the served generation.
    pub fn get_frames_blob(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        self.frames_blob_in(self.generation()?, id)
    }

    /// The take's compressed frames in generation `gen`.
    pub fn frames_blob_in(&self, gen: Generation, id: TakeId) -> Result<Option<Vec<u8>>> {
        if self.db.get(take_key(TAKE, id))?.is_none() {
            return Ok(None);
        }
        Ok(self.frames.get(frames_key(gen, id))?.map(|v| v.to_vec()))
    }

    /// The postings `(take, position)` of one n-gram at one level of the served generation,
    /// in take then position order.
    pub fn postings(&self, level: Level, gram: &[u32]) -> Result<Vec<(TakeId, u32)>> {
        self.postings_in(self.generation()?, level, gram)
    }

    /// The postings `(take, position)` of one n-gram at one level of generation `gen`, in take then
    /// position order.
    pub fn postings_in(
        &self,
        gen: Generation,
        level: Level,
        gram: &[u32],
    ) -> Result<Vec<(TakeId, u32)>> {
        let prefix = gram_prefix(gen, level, gram);
        let n = prefix.len();
        let mut out = Vec::new();
        for kv in self.db.scan_prefix(&prefix) {
            let (k, _) = kv?;
            if k.len() != n + 8 {
                return Err(StoreError::Corrupt("posting key length".into()));
            }
            out.push((be_u32(&k[n..]), be_u32(&k[n + 4..])));
        }
        Ok(out)
    }

    /// The takes that have no parts in generation `gen`, in id order.
    pub fn takes_missing_from(&self, gen: Generation) -> Result<Vec<TakeId>> {
        let have: HashSet<TakeId> = self
            .db
            .scan_prefix(gen_key(CLASSIFIED, gen))
            .keys()
            .map(|k| k.map(|k| be_u32(&k[5..])))
            .collect::<std::result::Result<_, _>>()?;
        Ok(self
            .db
            .scan_prefix([TAKE])
            .keys()
            .map(|k| k.map(|k| be_u32(&k[1..])))
            .collect::<std::result::Result<Vec<_>, _>>()?
            .into_iter()
            .filter(|id| !have.contains(id))
            .collect())
    }

    /// The calibration stored under `name` (serialised, opaque here).
    pub fn calibration(&self, name: &str) -> Result<Option<Vec<u8>>> {
        Ok(self.db.get(calibration_key(name))?.map(|v| v.to_vec()))
    }

    /// Every calibration, by name.
    pub fn calibrations(&self) -> Result<Vec<(String, Vec<u8>)>> {
        self.db
            .scan_prefix([CALIBRATION])
            .map(|kv| {
                let (k, v) = kv?;
                Ok((String::from_utf8_lossy(&k[1..]).into_owned(), v.to_vec()))
            })
            .collect()
    }

    /// Number of calibrations stored.
    pub fn calibration_count(&self) -> usize {
        self.db.scan_prefix([CALIBRATION]).count()
    }

    /// Checks that every key belongs to a committed take and every committed take is whole in
    /// the served generation.
    pub fn check(&self) -> Result<Consistency> {
        let config = self.config()?;
        let served = self.generations().served;
        let takes: HashMap<TakeId, TakeMeta> = self.takes()?.into_iter().collect();
        let mut c = Consistency {
            takes: takes.len(),
            ..Default::default()
        };
        let mut posted: HashMap<(TakeId, u16), usize> = HashMap::new();
        for kv in self.db.iter() {
            let (k, v) = kv?;
            let owner = owner_of(&k, &v);
            if let (Some(&POSTING), Some(id)) = (k.first(), owner) {
                if Some(be_u32(&k[1..])) == served {
                    c.postings += 1;
                    let level = u16::from_be_bytes([k[5], k[6]]);
                    *posted.entry((id, level)).or_default() += 1;
                }
            }
            if let Some(id) = owner {
                if !takes.contains_key(&id) {
                    c.orphan_keys += 1;
                }
            }
        }
        for kv in self.frames.iter() {
            let (k, _) = kv?;
            if !takes.contains_key(&be_u32(&k[4..])) {
                c.orphan_blobs += 1;
            }
        }
        for kv in self.originals.iter() {
            let (k, _) = kv?;
            if !takes.contains_key(&be_u32(&k)) {
                c.orphan_blobs += 1;
            }
        }
        let (Some(config), Some(gen)) = (config, served) else {
            return Ok(c);
        };
        let mut ids: Vec<&TakeId> = takes.keys().collect();
        ids.sort();
        for &id in ids {
            let meta = &takes[&id];
            let mut whole = self.take_id(&meta.name)? == Some(id)
                && self.db.get(classified_key(gen, id))?.is_some();
            for &level in &config.levels {
                match self.signature_in(gen, id, level)? {
                    None => whole = false,
                    Some(sig) => {
                        let want = grams(&sig.symbols(), config.q as usize).count();
                        let have = posted.get(&(id, level.code())).copied().unwrap_or(0);
                        whole &= want == have && sig.frames() == meta.frames;
                    }
                }
            }
            if !whole {
                c.incomplete_takes.push(meta.name.clone());
            }
        }
        Ok(c)
    }

    /// Sizes of the store's parts: takes, postings, symbols, blobs, disk.
    pub fn stats(&self) -> Result<StoreStats> {
        let config = self.config()?.unwrap_or_default();
        let takes = self.takes()?;
        let gen = self.generations().served;
        let mut symbols: Vec<(String, usize)> = config
            .levels
            .iter()
            .map(|l| (l.to_string(), 0usize))
            .collect();
        let mut postings = 0;
        let mut frames_blob_bytes = 0;
        if let Some(gen) = gen {
            for (id, _) in &takes {
                for (i, &level) in config.levels.iter().enumerate() {
                    symbols[i].1 += self.signature_in(gen, *id, level)?.map_or(0, |s| s.len());
                }
            }
            postings = self.db.scan_prefix(gen_key(POSTING, gen)).count();
            for kv in self.frames.scan_prefix(gen.to_be_bytes()) {
                frames_blob_bytes += kv?.1.len() as u64;
            }
        }
        let mut original_bytes = 0;
        for kv in self.originals.iter() {
            original_bytes += kv?.1.len() as u64;
        }
        Ok(StoreStats {
            takes: takes.len(),
            postings,
            symbols,
            frames_blob_bytes,
            original_bytes,
            disk_bytes: dir_size(&self.path),
        })
    }

    /// Ids of all takes with a signature at `level` in generation `gen`, with the signatures;
    /// for a full scan.
    pub fn all_signatures_in(
        &self,
        gen: Generation,
        level: Level,
    ) -> Result<Vec<(TakeId, Signature)>> {
        let ids: HashSet<TakeId> = self.takes()?.into_iter().map(|(id, _)| id).collect();
        let mut out = Vec::new();
        for kv in self.db.scan_prefix(gen_key(SIG, gen)) {
            let (k, v) = kv?;
            let id = be_u32(&k[5..]);
            let code = u16::from_be_bytes([k[9], k[10]]);
            if code == level.code() && ids.contains(&id) {
                out.push((
                    id,
                    Signature {
                        runs: decode("signature", &v)?,
                    },
                ));
            }
        }
        Ok(out)
    }

    /// [`Store::all_signatures_in`] the served generation.
    pub fn all_signatures(&self, level: Level) -> Result<Vec<(TakeId, Signature)>> {
        self.all_signatures_in(self.generation()?, level)
    }
}

/// Bytes allocated on disk to the files under `path` (sled files are sparse).
pub fn dir_size(path: &Path) -> u64 {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir(path) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) => m.blocks() * 512,
            Err(_) => 0,
        })
        .sum()
}
