//! The bone tables the viewer draws match the parsers' hierarchies on the bundled files, and the
//! rigidity tree (for label sets no table knows) recovers most of a real skeleton from motion.

use mocapdb::formats::{self, asf_amc, bvh};
use mocapdb::skeleton::{self, BoneSource, CMU_ASF, CMU_BVH};
use std::collections::BTreeSet;
use std::path::PathBuf;

fn sample(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/sample")
        .join(p)
}

fn edge(a: &str, b: &str) -> (String, String) {
    let (a, b) = (a.to_string(), b.to_string());
    if a < b {
        (a, b)
    } else {
        (b, a)
    }
}

fn bvh_edges(path: &str) -> BTreeSet<(String, String)> {
    let bytes = std::fs::read(sample(path)).unwrap();
    bvh::hierarchy("t", &bytes)
        .unwrap()
        .into_iter()
        .filter_map(|(j, p)| p.map(|p| edge(&j, &p)))
        .collect()
}

#[test]
fn the_bvh_table_is_the_files_hierarchy() {
    let table: BTreeSet<_> = CMU_BVH.iter().map(|(a, b)| edge(a, b)).collect();
    for f in ["bvh/02_03.bvh", "bvh/35_17.bvh"] {
        assert_eq!(bvh_edges(f), table, "{f}");
    }
}

#[test]
fn the_asf_table_is_the_files_hierarchy() {
    let sk =
        asf_amc::parse_asf("02.asf", &std::fs::read(sample("asfamc/02.asf")).unwrap()).unwrap();
    let parsed: BTreeSet<_> = sk
        .bones
        .iter()
        .map(|b| {
            edge(
                &b.name,
                b.parent.map_or("root", |p| sk.bones[p].name.as_str()),
            )
        })
        .collect();
    let table: BTreeSet<_> = CMU_ASF.iter().map(|(a, b)| edge(a, b)).collect();
    assert_eq!(parsed, table);
}

#[test]
fn bvh_and_amc_takes_get_their_skeleton_bones() {
    let take = formats::load(&sample("bvh/07_01.bvh")).unwrap();
    let b = skeleton::bones(&take.labels, &take.positions_mm);
    assert_eq!(b.source, BoneSource::CmuBvhSkeleton);
    assert_eq!(
        b.pairs.len(),
        take.labels.len() - 1,
        "a tree over every joint"
    );

    let take = formats::load(&sample("asfamc/02_01.amc")).unwrap();
    let b = skeleton::bones(&take.labels, &take.positions_mm);
    assert_eq!(b.source, BoneSource::CmuAsfSkeleton);
    assert_eq!(b.pairs.len(), take.labels.len() - 1);
}

#[test]
fn the_rigidity_tree_recovers_most_of_a_bvh_skeleton_from_motion_alone() {
    let take = formats::load(&sample("bvh/07_01.bvh")).unwrap();
    let truth = bvh_edges("bvh/07_01.bvh");
    let found: BTreeSet<_> = skeleton::rigidity_tree(take.labels.len(), &take.positions_mm)
        .into_iter()
        .map(|[a, b]| edge(&take.labels[a], &take.labels[b]))
        .collect();
    let right = found.intersection(&truth).count();
    eprintln!("rigidity tree: {right} of {} bones right", truth.len());
    // Rigid groups (pelvis, shoulders) admit several spanning trees; most bones must still be
    // found, far above what a random tree over 31 joints would get (about 2).
    assert!(right * 10 >= truth.len() * 7, "{right} of {}", truth.len());
}
