//! Several bodies in one service: marker takes (C3D) and skeleton takes (BVH, ASF/AMC) side by
//! side, each body with its store and model, one id space (issue 26).

use crate::api::helpers::*;
use crate::api::studio::{canonical_model, post_bytes};

/// A service holding the CMU marker body and the canonical humanoid, as a first start makes.
async fn two_bodies() -> TestApp {
    spawn_app(Options {
        extra_bodies: vec![canonical_model()],
        ..Default::default()
    })
    .await
}

/// A CMU BVH as a Mixamo export without toe joints: every joint under the `mixamorig:`
/// namespace (CMU's `LHipJoint` / `RHipJoint` renamed so that the Mixamo profile reads it),
/// `LeftToeBase` and `RightToeBase` cut (an End Site at the foot instead) with their channels.
pub fn toeless_mixamo(bvh: &str) -> String {
    let cut = ["LeftToeBase", "RightToeBase"];
    let mut out = Vec::new();
    // Channel columns to keep, in motion order.
    let mut keep: Vec<bool> = Vec::new();
    let mut lines = bvh.lines().peekable();
    let mut skipping = 0usize; // brace depth inside a cut joint
    let mut cut_offset = String::new();
    while let Some(line) = lines.next() {
        let t = line.trim();
        if t.starts_with("MOTION") {
            out.push(line.to_string());
            break;
        }
        if skipping > 0 {
            if t.starts_with("OFFSET") && cut_offset.is_empty() {
                cut_offset = t.to_string();
            }
            if let Some(n) = t.strip_prefix("CHANNELS ") {
                let n: usize = n.split_whitespace().next().unwrap().parse().unwrap();
                keep.extend(std::iter::repeat_n(false, n));
            }
            if t == "{" {
                skipping += 1;
            } else if t == "}" {
                skipping -= 1;
                if skipping == 1 {
                    // The cut joint's own closing brace follows its children's.
                }
                if skipping == 0 {
                    out.push(format!(
                        "End Site\n{{\n{}\n}}",
                        if cut_offset.is_empty() {
                            "OFFSET 0 0 0"
                        } else {
                            &cut_offset
                        }
                    ));
                    cut_offset.clear();
                }
            }
            continue;
        }
        if let Some(name) = t.strip_prefix("JOINT ") {
            if cut.contains(&name.trim()) {
                // Its opening brace comes next.
                let open = lines.next().unwrap();
                assert_eq!(open.trim(), "{");
                skipping = 1;
                continue;
            }
            let name = match name.trim() {
                "LHipJoint" => "LeftHipJoint",
                "RHipJoint" => "RightHipJoint",
                n => n,
            };
            out.push(format!("JOINT mixamorig:{name}"));
            continue;
        }
        if let Some(name) = t.strip_prefix("ROOT ") {
            out.push(format!("ROOT mixamorig:{}", name.trim()));
            continue;
        }
        if let Some(n) = t.strip_prefix("CHANNELS ") {
            let n: usize = n.split_whitespace().next().unwrap().parse().unwrap();
            keep.extend(std::iter::repeat_n(true, n));
        }
        out.push(line.to_string());
    }
    for line in lines {
        let vals: Vec<&str> = line.split_whitespace().collect();
        if vals.len() == keep.len() {
            let kept: Vec<&str> = vals
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(v, _)| *v)
                .collect();
            out.push(kept.join(" "));
        } else {
            out.push(line.to_string());
        }
    }
    out.join("\n") + "\n"
}

#[test]
fn the_toeless_mixamo_rig_reads_as_mixamo_without_toes() {
    let text = std::fs::read_to_string(sample("bvh/08_01.bvh")).unwrap();
    let toeless = toeless_mixamo(&text);
    let imp = mocapdb::import::parse_bytes(
        mocapdb::formats::Kind::Bvh,
        "toeless",
        toeless.as_bytes(),
        &mocapdb::import::ImportOptions::default(),
    )
    .unwrap();
    assert_eq!(
        imp.info.profile.as_deref(),
        Some("mixamo"),
        "{:?}",
        imp.info
    );
    assert!(imp.info.lacking.contains(&"left_toe".to_string()));
    assert!(imp.info.lacking.contains(&"right_toe".to_string()));
    assert!(!imp.take.labels.iter().any(|l| l.ends_with("_toe")));
    // The other joints are where the CMU rig puts them.
    let full = mocapdb::import::load(
        &sample("bvh/08_01.bvh"),
        &mocapdb::import::ImportOptions::default(),
    )
    .unwrap()
    .take;
    let (a, b) = (
        imp.take.point_index("left_ankle").unwrap(),
        full.point_index("left_ankle").unwrap(),
    );
    let (pa, pb) = (imp.take.position(40, a), full.position(40, b));
    for c in 0..3 {
        assert!((pa[c] - pb[c]).abs() < 0.01, "{pa:?} vs {pb:?}");
    }
}

#[tokio::test]
async fn marker_and_skeleton_takes_go_to_their_bodies_and_answer_within_them() {
    let app = two_bodies().await;
    let (s, v) = app.get_json("/v1/bodies").await;
    assert_eq!(s, 200, "{v}");
    let names: Vec<&str> = (v["bodies"].as_array().unwrap().iter())
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["cmu-41", "canonical-humanoid"], "{v}");
    assert_eq!(v["bodies"][0]["default"], true);

    // Every kind of file goes in, each to its body.
    let (s, c3d) = app.post_file("/v1/takes?name=walk", "c3d/07_12.c3d").await;
    assert_eq!((s, c3d["body"].as_str()), (201, Some("cmu-41")), "{c3d}");
    let (s, c3d2) = app.post_file("/v1/takes?name=jump", "c3d/85_02.c3d").await;
    assert_eq!((s, c3d2["body"].as_str()), (201, Some("cmu-41")), "{c3d2}");
    // The same name in another body is another take.
    let (s, bvh) = app.post_file("/v1/takes?name=walk", "bvh/07_02.bvh").await;
    assert_eq!(
        (s, bvh["body"].as_str()),
        (201, Some("canonical-humanoid")),
        "{bvh}"
    );
    assert_ne!(bvh["id"], c3d["id"]);
    let text = std::fs::read_to_string(sample("bvh/08_01.bvh")).unwrap();
    let (s, toeless) = post_bytes(
        &app,
        "/v1/takes?name=toeless&format=bvh",
        toeless_mixamo(&text).into_bytes(),
    )
    .await;
    assert_eq!(
        (s, toeless["body"].as_str()),
        (201, Some("canonical-humanoid")),
        "{toeless}"
    );
    assert_eq!(
        toeless["import"]["estimated"],
        serde_json::json!(["left_toe", "right_toe"]),
        "{toeless}"
    );
    let bandai = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/bandai/set2-normal/dataset-2_walk_normal_001.bvh");
    if let Ok(bytes) = std::fs::read(&bandai) {
        let (s, v) = post_bytes(&app, "/v1/takes?name=bandai-walk&format=bvh", bytes).await;
        assert_eq!(
            (s, v["body"].as_str()),
            (201, Some("canonical-humanoid")),
            "{v}"
        );
    }
    // Ids are one space across bodies; the listing merges them in id order and says the body.
    let (_, list) = app.get_json("/v1/takes?limit=100").await;
    let ids: Vec<u64> = (list["takes"].as_array().unwrap().iter())
        .map(|t| t["id"].as_u64().unwrap())
        .collect();
    let mut sorted = ids.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(ids, sorted, "{list}");
    let (_, skel) = app.get_json("/v1/takes?body=canonical-humanoid").await;
    assert!(skel["takes"]
        .as_array()
        .unwrap()
        .iter()
        .all(|t| t["body"] == "canonical-humanoid"));
    // The toes the rig lacked are in its frames, estimated.
    let (s, fr) = app
        .get_json(&format!("/v1/takes/{}/frames?to=10", toeless["id"]))
        .await;
    assert_eq!(s, 200, "{fr}");
    let labels: Vec<&str> = (fr["labels"].as_array().unwrap().iter())
        .map(|l| l.as_str().unwrap())
        .collect();
    let toe = labels.iter().position(|l| *l == "left_toe").unwrap();
    assert!(fr["frames"][5][3 * toe].as_f64().is_some(), "{fr}");
    // Nearer the toes the rig had than the ankle is (the guess without a model): the whole
    // take's frames against the original's joints (a performer the model was not trained on).
    let (s, fr) = app
        .get_json(&format!("/v1/takes/{}/frames", toeless["id"]))
        .await;
    assert_eq!(s, 200);
    let truth = mocapdb::import::load(
        &sample("bvh/08_01.bvh"),
        &mocapdb::import::ImportOptions::default(),
    )
    .unwrap()
    .take;
    let (t_toe, t_ankle) = (
        truth.point_index("left_toe").unwrap(),
        truth.point_index("left_ankle").unwrap(),
    );
    let (mut est_sq, mut ankle_sq, mut n) = (0.0, 0.0, 0);
    for (f, row) in fr["frames"].as_array().unwrap().iter().enumerate() {
        let (t, a) = (truth.position(f, t_toe), truth.position(f, t_ankle));
        let e: Vec<f64> = (0..3).map(|c| row[3 * toe + c].as_f64().unwrap()).collect();
        est_sq += (0..3).map(|c| (e[c] - t[c] as f64).powi(2)).sum::<f64>();
        ankle_sq += (0..3)
            .map(|c| (a[c] as f64 - t[c] as f64).powi(2))
            .sum::<f64>();
        n += 1;
    }
    let (est, ankle) = ((est_sq / n as f64).sqrt(), (ankle_sq / n as f64).sqrt());
    eprintln!(
        "toeless 08_01: estimated left toe {est:.1} mm RMS from the truth, the ankle {ankle:.1} mm"
    );
    assert!(
        est < 0.6 * ankle,
        "estimated toe {est:.1} mm, ankle {ankle:.1} mm"
    );

    // Retrain, no parameters: every body with enough takes.
    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    let done = crate::api::retrain::wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let trained: Vec<&str> = (done["result"]["bodies"].as_array().unwrap().iter())
        .map(|b| b["body"].as_str().unwrap())
        .collect();
    assert_eq!(trained, ["cmu-41", "canonical-humanoid"], "{done}");
    let (_, m) = app.get_json("/v1/model?body=canonical-humanoid").await;
    assert_eq!(
        (m["body"].as_str(), m["generation"].as_u64()),
        (Some("canonical-humanoid"), Some(2))
    );

    // A search by a skeleton take's frames returns skeleton takes; by a C3D take, marker takes.
    let walk = mocapdb::import::load(
        &sample("bvh/07_02.bvh"),
        &mocapdb::import::ImportOptions::default(),
    )
    .unwrap()
    .take;
    let mut q = serde_json::json!({"k": 3});
    q["frames"] = frames_body(
        &walk,
        &m["markers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l.as_str().unwrap().to_string())
            .collect::<Vec<_>>(),
        0..120,
    );
    let (s, v) = app.post_json("/v1/search", &q).await;
    assert_eq!(
        (s, v["body"].as_str()),
        (200, Some("canonical-humanoid")),
        "{v}"
    );
    let hits = v["hits"].as_array().unwrap();
    assert!(!hits.is_empty(), "{v}");
    for h in hits {
        let (_, t) = app.get_json(&format!("/v1/takes/{}", h["take"])).await;
        assert_eq!(t["body"], "canonical-humanoid", "{t}");
    }
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": c3d["id"], "from": 0, "to": 120, "k": 3}),
        )
        .await;
    assert_eq!((s, v["body"].as_str()), (200, Some("cmu-41")), "{v}");
    for h in v["hits"].as_array().unwrap() {
        let (_, t) = app.get_json(&format!("/v1/takes/{}", h["take"])).await;
        assert_eq!(t["body"], "cmu-41", "{t}");
    }

    // Estimate and fill on both bodies.
    let principal: Vec<String> = (m["principal_markers"].as_array().unwrap().iter())
        .chain(m["root_markers"].as_array().unwrap())
        .map(|l| l.as_str().unwrap().to_string())
        .collect();
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&walk, &principal, 0..60))
        .await;
    assert_eq!(
        (s, v["body"].as_str()),
        (200, Some("canonical-humanoid")),
        "{v}"
    );
    assert_eq!(v["frames"].as_array().unwrap().len(), 60);
    let c3d_take = mocapdb::formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let (s, v) = app
        .post_json(
            "/v1/estimate",
            &frames_body(&c3d_take, &given_labels(), 0..60),
        )
        .await;
    assert_eq!((s, v["body"].as_str()), (200, Some("cmu-41")), "{v}");
    for id in [&c3d["id"], &bvh["id"]] {
        let (s, v) = app
            .get_json(&format!("/v1/takes/{id}/frames?fill=true&to=100"))
            .await;
        assert_eq!(s, 200, "{v}");
    }

    // Bad input: a body that is not there, a retrain of a body with too few takes.
    let (s, v) = app.get_json("/v1/model?body=plug-in-gait").await;
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
    assert!(v["error"]["message"]
        .as_str()
        .unwrap()
        .contains("canonical-humanoid"));
    let (s, v) = app
        .post_file("/v1/takes?body=nobody", "c3d/07_12.c3d")
        .await;
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
}

#[tokio::test]
async fn a_retrain_leaves_a_body_with_too_few_takes_and_refuses_it_by_name() {
    let app = two_bodies().await;
    for (name, f) in [("walk", "c3d/07_12.c3d"), ("jump", "c3d/85_02.c3d")] {
        let (s, v) = app.post_file(&format!("/v1/takes?name={name}"), f).await;
        assert_eq!(s, 201, "{v}");
    }
    let (s, one) = app.post_file("/v1/takes?name=one", "bvh/07_02.bvh").await;
    assert_eq!(s, 201, "{one}");
    let (s, v) = app
        .post_json(
            "/v1/model/retrain?body=canonical-humanoid",
            &serde_json::json!({}),
        )
        .await;
    assert_eq!((s, code(&v)), (409, "too_few_takes"), "{v}");
    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    let done = crate::api::retrain::wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(
        done["result"]["bodies"].as_array().unwrap().len(),
        1,
        "{done}"
    );
    assert_eq!(
        done["result"]["skipped"][0]["body"], "canonical-humanoid",
        "{done}"
    );
    // Nothing moved: the skeleton take is still its body's, at generation 1.
    let (_, t) = app.get_json(&format!("/v1/takes/{}", one["id"])).await;
    assert_eq!(t["body"], "canonical-humanoid", "{t}");
    let (_, m) = app.get_json("/v1/model?body=canonical-humanoid").await;
    assert_eq!(m["generation"], 1, "{m}");
}

#[tokio::test]
async fn the_same_bytes_under_the_same_name_keep_the_take_even_with_replace() {
    let app = two_bodies().await;
    let (s, first) = app
        .post_file("/v1/takes?name=walk&tags=keep", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 201, "{first}");
    let (s, again) = app
        .post_file("/v1/takes?name=walk&replace=true", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 200, "{again}");
    assert_eq!(again["id"], first["id"], "{again}");
    assert_eq!(again["tags"], serde_json::json!(["keep"]), "{again}");
    // Other bytes do replace.
    let (s, other) = app
        .post_file("/v1/takes?name=walk&replace=true", "c3d/85_02.c3d")
        .await;
    assert_eq!(s, 201, "{other}");
    assert_ne!(other["id"], first["id"]);
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 1, "{list}");
}

#[tokio::test]
async fn a_skeleton_missing_most_of_the_body_is_refused_with_the_reason() {
    let app = two_bodies().await;
    // Pelvis and legs only: the canonical body's arms, spine and head are lacking.
    let bvh = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT LeftUpLeg
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftLeg
    {
      OFFSET 0 -45 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 -45 0
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -10 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT RightLeg
    {
      OFFSET 0 -45 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 -45 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 95 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
0 95 1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
";
    let (s, v) = post_bytes(
        &app,
        "/v1/takes?name=legs&format=bvh&unit=cm&unit_force=true",
        bvh.as_bytes().to_vec(),
    )
    .await;
    assert_eq!((s, code(&v)), (422, "missing_markers"), "{v}");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("at most"), "{msg}");
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 0, "{list}");
}

/// A bundled CMU C3D as a Plug-in Gait capture: the four waist markers under Plug-in Gait's
/// pelvis names (`LASI RASI LPSI RPSI`), so the labels read as `plug-in-gait`, a marker set
/// the test service has no model of.
fn as_plug_in_gait(file: &str) -> Vec<u8> {
    let bytes = std::fs::read(sample(file)).unwrap();
    let mut take = mocapdb::formats::c3d::parse(file, &bytes).unwrap();
    for l in take.labels.iter_mut() {
        let to = match l.as_str() {
            "LFWT" => "LASI",
            "RFWT" => "RASI",
            "LBWT" => "LPSI",
            "RBWT" => "RPSI",
            _ => continue,
        };
        *l = to.to_string();
    }
    mocapdb::formats::c3d::write(&take)
}

#[tokio::test]
async fn a_marker_set_without_a_model_keeps_its_takes_until_its_first_retrain_trains_one() {
    let app = spawn_app(Options {
        extra_bodies: vec![canonical_model()],
        make_bodies: true,
        ..Default::default()
    })
    .await;
    // A request that stores nothing makes no body.
    let (s, v) = post_bytes(
        &app,
        "/v1/import?format=c3d",
        as_plug_in_gait("c3d/07_01.c3d"),
    )
    .await;
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
    let (_, b) = app.get_json("/v1/bodies").await;
    assert_eq!(b["bodies"].as_array().unwrap().len(), 2, "{b}");
    // Two Plug-in Gait captures: kept in a body of their own, without a model yet.
    let mut ids = Vec::new();
    for (name, f) in [("pig-walk", "c3d/07_01.c3d"), ("pig-run", "c3d/02_01.c3d")] {
        let url = format!("/v1/takes?name={name}&format=c3d&tags=session-1");
        let (s, v) = post_bytes(&app, &url, as_plug_in_gait(f)).await;
        assert_eq!(s, 201, "{v}");
        assert_eq!(
            (v["body"].as_str(), &v["model"]),
            (Some("plug-in-gait"), &serde_json::json!(false)),
            "{v}"
        );
        ids.push(v["id"].as_u64().unwrap());
    }
    let (_, b) = app.get_json("/v1/bodies").await;
    let pig = (b["bodies"].as_array().unwrap().iter())
        .find(|x| x["name"] == "plug-in-gait")
        .unwrap_or_else(|| panic!("{b}"));
    assert_eq!(
        (&pig["model"], &pig["takes"], &pig["generation"]),
        (
            &serde_json::json!(false),
            &serde_json::json!(2),
            &serde_json::Value::Null
        ),
        "{b}"
    );
    // What needs no model answers: the listing, the take, its frames (from the original,
    // every format), its original, its tags.
    let id = ids[0];
    let (_, list) = app.get_json("/v1/takes?body=plug-in-gait").await;
    assert_eq!(list["total"], 2, "{list}");
    assert_eq!(list["takes"][0]["model"], false, "{list}");
    let (s, t) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!((s, t["body"].as_str()), (200, Some("plug-in-gait")), "{t}");
    let (s, f) = app.get_json(&format!("/v1/takes/{id}/frames?to=10")).await;
    assert_eq!(s, 200, "{f}");
    assert_eq!(f["frames"].as_array().unwrap().len(), 10, "{f}");
    let labels: Vec<&str> = (f["labels"].as_array().unwrap().iter())
        .map(|l| l.as_str().unwrap())
        .collect();
    assert!(
        labels.contains(&"LASI") && !labels.contains(&"LFWT"),
        "{labels:?}"
    );
    let (s, _, c3d) = app
        .get_raw(&format!("/v1/takes/{id}/frames?format=c3d&to=10"))
        .await;
    assert_eq!(s, 200);
    assert_eq!(
        mocapdb::formats::c3d::parse("x", &c3d).unwrap().frames(),
        10
    );
    let (s, _, original) = app.get_raw(&format!("/v1/takes/{id}/original")).await;
    assert_eq!((s, original), (200, as_plug_in_gait("c3d/07_01.c3d")));
    let r = app
        .client
        .patch(app.url(&format!("/v1/takes/{id}")))
        .json(&serde_json::json!({"add": ["walk"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    // What needs a model says so, naming the body and the way out.
    let (s, v) = app.get_json("/v1/model?body=plug-in-gait").await;
    assert_eq!((s, code(&v)), (409, "no_model"), "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("retrain?body=plug-in-gait"),
        "{v}"
    );
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": id, "from": 0, "to": 60}),
        )
        .await;
    assert_eq!((s, code(&v)), (409, "no_model"), "{v}");
    let (s, v) = app
        .get_json(&format!("/v1/takes/{id}/frames?fill=true"))
        .await;
    assert_eq!((s, code(&v)), (409, "no_model"), "{v}");
    // The first retrain trains it on its originals; ids, names and tags stay.
    let (s, job) = app
        .post_json(
            "/v1/model/retrain?body=plug-in-gait",
            &serde_json::json!({}),
        )
        .await;
    assert_eq!(s, 202, "{job}");
    let done = crate::api::retrain::wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(
        done["result"]["bodies"][0]["body"], "plug-in-gait",
        "{done}"
    );
    // Its first model: nothing was served before it.
    let report = &done["result"]["bodies"][0];
    assert_eq!(
        (&report["old_generation"], &report["new_generation"]),
        (&serde_json::json!(0), &serde_json::json!(1)),
        "{done}"
    );
    let (_, b) = app.get_json("/v1/bodies").await;
    let pig = (b["bodies"].as_array().unwrap().iter())
        .find(|x| x["name"] == "plug-in-gait")
        .unwrap_or_else(|| panic!("{b}"));
    assert_eq!(
        (&pig["model"], &pig["generation"]),
        (&serde_json::json!(true), &serde_json::json!(1)),
        "{b}"
    );
    assert!(
        pig["markers"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m == "LASI"),
        "{pig}"
    );
    let (_, t) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!(
        (&t["model"], &t["tags"]),
        (
            &serde_json::json!(true),
            &serde_json::json!(["session-1", "walk"])
        ),
        "{t}"
    );
    assert!(t["classified_frames"].as_u64().unwrap() > 0, "{t}");
    // Now it searches, within its body.
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": id, "from": 0, "to": 60}),
        )
        .await;
    assert_eq!((s, v["body"].as_str()), (200, Some("plug-in-gait")), "{v}");
    let hit_ids: Vec<u64> = (v["hits"].as_array().unwrap().iter())
        .map(|h| h["take"].as_u64().unwrap())
        .collect();
    assert!(hit_ids.iter().all(|h| ids.contains(h)), "{v}");
    // A third take goes straight to the model now.
    let (s, v) = post_bytes(
        &app,
        "/v1/takes?name=pig-punch&format=c3d",
        as_plug_in_gait("c3d/85_02.c3d"),
    )
    .await;
    assert_eq!((s, &v["model"]), (201, &serde_json::json!(true)), "{v}");
    assert!(v["classified_frames"].as_u64().unwrap() > 0, "{v}");
}
