use super::*;

fn labelled(name: &str, source: Source, label: &str, style: Option<&str>) -> LabelledTake {
    LabelledTake {
        take: Take {
            name: name.into(),
            fps: 30.0,
            labels: vec![],
            positions_mm: vec![],
            missing: vec![],
        },
        source,
        label: Some(label.into()),
        style: style.map(str::to_string),
    }
}

#[test]
fn the_query_style_is_held_out() {
    let inputs = vec![
        labelled("02_01", Source::Cmu, "walk", None),
        labelled(
            "dataset-1_walk_angry_001",
            Source::Bandai,
            "walk",
            Some("angry"),
        ),
        labelled(
            "dataset-1_bow_angry_001",
            Source::Bandai,
            "bow",
            Some("angry"),
        ),
        labelled(
            "dataset-1_walk_happy_001",
            Source::Bandai,
            "walk",
            Some("happy"),
        ),
    ];
    let queries = vec![
        inputs[3].clone(),
        inputs[2].clone(),
        inputs[1].clone(),
        inputs[1].clone(),
    ];
    let cfg = CrossConfig {
        query_styles: vec!["angry".into()],
        ..Default::default()
    };
    let (q, d) = cross_split(&inputs, &queries, &cfg);
    // Only the angry walk (once); bow is not a walk or run.
    assert_eq!(q, [2]);
    // Angry takes are out of the database even when they are not queries.
    assert_eq!(d, [0, 3]);
    let every = CrossConfig {
        query_contents: vec![],
        ..cfg
    };
    let (q, d) = cross_split(&inputs, &queries, &every);
    assert_eq!(q, [1, 2]);
    assert_eq!(d, [0, 3]);
}

#[test]
fn resampling_keeps_the_name_and_sets_the_rate() {
    let take = Take {
        name: "t".into(),
        fps: 120.0,
        labels: vec!["a".into()],
        positions_mm: (0..121 * 3).map(|i| i as f32).collect(),
        missing: vec![false; 121],
    };
    let (r, changed) = resample_to(&take, 30.0);
    assert!(changed);
    assert_eq!((r.name.as_str(), r.fps, r.frames()), ("t", 30.0, 31));
    let (same, changed) = resample_to(&r, 30.01);
    assert!(!changed);
    assert_eq!(same, r);
}
