//! Backup and restore: consistency under concurrent writes, and restores a crash cut short.

use super::*;
use crate::signature::{Level, Run, Signature, SignatureParams};
use crate::store::{IndexConfig, NewTake, TakeAttrs};

fn sig(symbols: &[u32]) -> Signature {
    Signature {
        runs: symbols
            .iter()
            .enumerate()
            .map(|(i, &s)| Run {
                symbol: s,
                start: 4 * i as u32,
                end: 4 * i as u32 + 4,
            })
            .collect(),
    }
}

/// A store of three takes with frames, originals, tags and a calibration.
fn store(dir: &Path) -> Store {
    let s = Store::open(dir, true).unwrap();
    let config = IndexConfig {
        q: 2,
        levels: vec![Level::Leaf],
        signature: SignatureParams::plain(),
    };
    s.bind(b"model one", Some(&config)).unwrap();
    for (i, name) in ["walk", "run", "jump"].iter().enumerate() {
        let meta = TakeMeta {
            name: name.to_string(),
            source: format!("test/{name}"),
            fps: 120.0,
            frames: 20,
            classified_frames: 20,
        };
        let attrs = TakeAttrs {
            tags: vec![format!("tag-{i}"), "all".into()],
            sha256: None,
            idempotency_key: Some(format!("key-{i}")),
        };
        let gen = s.generation().unwrap();
        s.put_take_in(
            gen,
            NewTake {
                meta: &meta,
                signatures: &[sig(&[1, 2, 3, i as u32 + 4, 2])],
                frames_blob: Some(vec![i as u8; 50_000]),
                import: Some(b"{}"),
                original: Some(vec![i as u8 + 100; 30_000]),
                attrs: Some(&attrs),
            },
        )
        .unwrap();
    }
    s.insert_calibration("p07", b"{\"x\":1}").unwrap();
    s.flush().unwrap();
    s
}

/// A sink that runs `hook` once, when the header of the first entry whose path starts with
/// `at` goes out (the archive writer writes each header in one call).
struct Hooked<F: FnMut()> {
    out: Vec<u8>,
    at: &'static str,
    hook: Option<F>,
}

impl<F: FnMut()> Write for Hooked<F> {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if b.len() == 512 && b.starts_with(self.at.as_bytes()) {
            if let Some(mut h) = self.hook.take() {
                h();
            }
        }
        self.out.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn a_take_deleted_while_it_is_backed_up_is_restored_whole_or_not_at_all() {
    let dir = tempfile::tempdir().unwrap();
    let s = store(&dir.path().join("store"));
    let ids: Vec<TakeId> = s.takes().unwrap().into_iter().map(|(id, _)| id).collect();
    let source = Source {
        store: s.clone(),
        dir: String::new(),
        body: "test".into(),
        files: Vec::new(),
    };
    // The default tree (records, names, tags) and the frames are archived when the
    // originals' entry starts; the take deleted then has a record but no original there.
    let gone = ids[1];
    let s2 = s.clone();
    let mut sink = Hooked {
        out: Vec::new(),
        at: "stores/0/trees/originals/",
        hook: Some(move || assert!(s2.delete_take(gone).unwrap())),
    };
    let m = write(std::slice::from_ref(&source), &mut sink).unwrap();
    assert!(sink.hook.is_none(), "the hook ran");
    assert_eq!(m.stores[0].deleted_during, vec![gone]);
    assert_eq!(m.stores[0].takes, 2);
    // A take stored after the backup began is not in it.
    let path = dir.path().join("b.tar");
    std::fs::write(&path, &sink.out).unwrap();
    let target = dir.path().join("restored");
    let r = restore(&path, &target).unwrap();
    assert_eq!((r.stores[0].takes, r.stores[0].generation), (2, Some(1)));
    let back = Store::open(&target, false).unwrap();
    let c = back.check().unwrap();
    assert_eq!((c.takes, c.orphan_keys, c.orphan_blobs), (2, 0, 0));
    assert!(c.incomplete_takes.is_empty());
    assert_eq!(back.take(gone).unwrap(), None);
    for &id in [ids[0], ids[2]].iter() {
        assert_eq!(back.take(id).unwrap(), s.take(id).unwrap());
        assert_eq!(back.take_attrs(id).unwrap(), s.take_attrs(id).unwrap());
        assert_eq!(back.original(id).unwrap(), s.original(id).unwrap());
        assert_eq!(
            back.get_frames_blob(id).unwrap(),
            s.get_frames_blob(id).unwrap()
        );
    }
    let all = crate::store::TakeFilter {
        tags: vec!["all".into()],
        name_prefix: None,
    };
    assert_eq!(back.matching_takes(&all).unwrap().len(), 2);
    assert_eq!(back.take_of_idempotency_key("key-2").unwrap(), Some(ids[2]));
    assert_eq!(back.take_of_idempotency_key("key-1").unwrap(), None);
    assert_eq!(
        back.calibration("p07").unwrap().as_deref(),
        Some(&b"{\"x\":1}"[..])
    );
    assert_eq!(back.fingerprint().unwrap(), s.fingerprint().unwrap());
    assert_eq!(back.next_take_id(), s.next_take_id());
}

/// An archive of two bodies' stores (the second with a `body.json`), written to
/// `<dir>/b.tar`; returns its path and the two source stores.
fn two_bodies(dir: &Path) -> (PathBuf, Store, Store) {
    let (a, b) = (store(&dir.join("a")), store(&dir.join("b")));
    let body_json = dir.join("body.json");
    std::fs::write(&body_json, b"{\"name\":\"second\"}").unwrap();
    let sources = [
        Source {
            store: a.clone(),
            dir: String::new(),
            body: "first".into(),
            files: Vec::new(),
        },
        Source {
            store: b.clone(),
            dir: "second".into(),
            body: "second".into(),
            files: vec![body_json],
        },
    ];
    let mut out = Vec::new();
    write(&sources, &mut out).unwrap();
    let path = dir.join("b.tar");
    std::fs::write(&path, out).unwrap();
    (path, a, b)
}

/// Both restored stores open and hold their sources' takes.
fn assert_restored(target: &Path, a: &Store, b: &Store) {
    let second = sibling(target, ".bodies").join("second");
    for (path, source) in [(target.to_path_buf(), a), (second.join("store"), b)] {
        let back = Store::open(&path, false).unwrap();
        assert_eq!(back.fingerprint().unwrap(), source.fingerprint().unwrap());
        assert_eq!(back.takes().unwrap(), source.takes().unwrap());
    }
    assert!(second.join("body.json").exists());
    assert!(!sibling(target, ".restoring").exists());
}

#[test]
fn a_restore_stopped_between_its_renames_is_finished_by_the_next_open() {
    let dir = tempfile::tempdir().unwrap();
    let (path, a, b) = two_bodies(dir.path());
    let target = dir.path().join("restored");
    let r = restore(&path, &target).unwrap();
    assert_eq!(r.stores.len(), 2);
    assert_restored(&target, &a, &b);
    // The same restore again, stopped after the other bodies moved: the first body's
    // store is not in place yet, and opening it finishes the restore, not a new store.
    let again = dir.path().join("again");
    let tmp = sibling(&again, ".restoring");
    std::fs::create_dir_all(&tmp).unwrap();
    let checked = verify(&path).unwrap();
    load(&path, &checked.manifest, &tmp).unwrap();
    mark_restored(&tmp).unwrap();
    std::fs::rename(tmp.join("bodies"), sibling(&again, ".bodies")).unwrap();
    assert!(!again.exists());
    assert_restored(&again, &a, &b);
    // Stopped before either rename: a restore started again finishes it and says so.
    let third = dir.path().join("third");
    let tmp = sibling(&third, ".restoring");
    std::fs::create_dir_all(&tmp).unwrap();
    load(&path, &checked.manifest, &tmp).unwrap();
    mark_restored(&tmp).unwrap();
    let e = restore(&path, &third).unwrap_err().to_string();
    assert!(e.contains("interrupted") && e.contains("finished"), "{e}");
    assert_restored(&third, &a, &b);
}

#[test]
fn a_restore_stopped_before_its_stores_were_checked_is_removed_and_nothing_opens() {
    let dir = tempfile::tempdir().unwrap();
    let (path, a, b) = two_bodies(dir.path());
    let target = dir.path().join("restored");
    let tmp = sibling(&target, ".restoring");
    std::fs::create_dir_all(&tmp).unwrap();
    let checked = verify(&path).unwrap();
    load(&path, &checked.manifest, &tmp).unwrap();
    // No mark: the build is not known whole, so it is removed, not moved into place.
    assert!(matches!(
        Store::open(&target, false),
        Err(StoreError::Missing(_))
    ));
    assert!(!tmp.exists() && !sibling(&target, ".bodies").exists());
    // A marked restore whose destination holds another store is refused, not merged.
    std::fs::create_dir_all(&tmp).unwrap();
    load(&path, &checked.manifest, &tmp).unwrap();
    mark_restored(&tmp).unwrap();
    drop(Store::open(&dir.path().join("other"), true).unwrap());
    std::fs::rename(dir.path().join("other"), &target).unwrap();
    let e = restore(&path, &target).unwrap_err().to_string();
    assert!(e.contains("cannot be finished"), "{e}");
    assert!(tmp.join(RESTORED).exists());
    std::fs::remove_dir_all(&target).unwrap();
    assert!(recover(&target).unwrap());
    assert_restored(&target, &a, &b);
}
