//! `examples/paper_environment.json` is the paper's setting: 7 unit links of width 0.2, one
//! convex obstacle in the reachable workspace at a mean distance of 1.5 to 2 from uniform
//! configurations (the paper reports about 1.7), simulated noise 0.05, 500 training samples;
//! `examples/paper_field_environment.json` is the same with the workspace field model.

use crate::support::*;
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::robot::{Arm, Link};
use serde_json::json;

#[test]
fn paper_environment_is_the_papers_setting() {
    let spec = paper_spec();
    let links = spec["robot"]["links"].as_array().expect("links");
    assert_eq!(links.len(), 7);
    for l in links {
        assert_eq!(*l, json!({"length": 1.0, "width": 0.2}));
    }
    assert_eq!(
        spec["oracle"],
        json!({"kind": "simulated", "noise_std": 0.05, "seed": 1})
    );
    assert_eq!(spec["model"]["kernel"], json!("fk"));
    assert!(
        spec["model"]["hyperparameters"].is_null(),
        "hyperparameters are fitted"
    );
    assert_eq!(spec["training"], json!({"samples": 500, "seed": 7}));

    let obstacles = spec["obstacles"].as_array().expect("obstacles");
    assert_eq!(obstacles.len(), 1);
    let polygon: Vec<[f64; 2]> =
        serde_json::from_value(obstacles[0]["polygon"].clone()).expect("polygon");
    let obstacle = Obstacle::new(0, polygon.clone()).expect("a valid convex polygon");
    let arm = Arm::new(
        (0..7)
            .map(|_| Link {
                length: 1.0,
                width: 0.2,
            })
            .collect(),
        None,
    )
    .expect("arm");
    // inside the reachable workspace
    let reach = arm.reach();
    assert!(polygon.iter().all(|v| v[0].hypot(v[1]) < reach));
    let scene = Scene::new(arm, vec![obstacle]);
    let qs = configurations(7, 4000, 2024);
    let d: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    println!("paper environment: mean distance {mean:.3} over 4000 uniform configurations");
    assert!(
        (1.5..=2.0).contains(&mean),
        "mean distance {mean}, want 1.5 to 2"
    );
    // both sides of the surface occur, so TNMSE is defined
    let negative = d.iter().filter(|x| **x < 0.0).count();
    assert!(
        negative > 20,
        "{negative} penetrating configurations of 4000"
    );
}

#[test]
fn the_field_example_is_the_paper_environment_with_a_field_model() {
    let text = std::fs::read_to_string(repo_root().join("examples/paper_field_environment.json"))
        .expect("examples/paper_field_environment.json");
    let field: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let mut paper = paper_spec();
    paper["model"] = json!({"kind": "field", "resolution": null, "smoothing": null,
                            "max_samples": 5000});
    assert_eq!(field, paper);
    let (spec, _) = clearance_api::spec::EnvironmentSpec::parse_text(&text).expect("parses");
    spec.validate().expect("valid");
}
