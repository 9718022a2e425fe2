use super::*;
use crate::store::SqliteStore;
use clearance_api::query::QueryMode;
use clearance_core::cancel::Cancel;
use clearance_core::hybrid::Source;
use clearance_core::model::Model;
use serde_json::json;

fn spec(samples: usize) -> serde_json::Value {
    json!({
        "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]},
        "obstacles": [{"polygon": [[2.5, -0.5], [3.5, -0.5], [3.5, 0.5], [2.5, 0.5]]}],
        "oracle": {"kind": "simulated", "noise_std": 0.02, "seed": 1},
        "model": {"kernel": "fk", "hyperparameters": null, "max_samples": 60},
        "training": {"samples": samples, "seed": 7}
    })
}

fn open(dir: &std::path::Path) -> Arc<Registry> {
    let store = Arc::new(SqliteStore::open(dir).unwrap());
    let registry = Arc::new(Registry::new(store, RegistryOptions::default()));
    registry.rebuild().unwrap();
    registry
}

fn grid() -> Vec<Vec<f64>> {
    (0..25)
        .map(|i| vec![-3.0 + 0.25 * i as f64, 1.5 - 0.12 * i as f64])
        .collect()
}

fn query(mode: QueryMode, threshold: f64) -> QueryRequest {
    QueryRequest {
        configurations: grid(),
        mode,
        confidence: 0.95,
        threshold,
        oracle_samples: 4,
        gradient: true,
        model_version: None,
    }
}

fn samples(n: usize, offset: f64) -> SamplesRequest {
    let configurations: Vec<Vec<f64>> =
        (0..n).map(|i| vec![offset + 0.1 * i as f64, 0.3]).collect();
    SamplesRequest {
        distances: configurations.iter().map(|q| 1.0 + 0.1 * q[0]).collect(),
        configurations,
        refit: false,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn put_replace_append_and_delete_bump_versions() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    let (env, created) = registry.put("arm".into(), spec(40)).await.unwrap();
    assert!(created);
    assert_eq!((env.model_version, env.model.len()), (1, 40));
    let state = env.state();
    assert_eq!(state.dof, 2);
    assert_eq!(state.spec, spec(40));
    assert!(state.calibrated);
    let (env, created) = registry.put("arm".into(), spec(30)).await.unwrap();
    assert!(!created);
    assert_eq!((env.model_version, env.model.len()), (2, 30));

    let old = registry.get("arm").unwrap();
    let env = registry
        .append("arm".into(), samples(5, 0.0))
        .await
        .unwrap();
    assert_eq!((env.model_version, env.model.len()), (3, 35));
    assert_eq!(env.state().hyperparameters, old.state().hyperparameters);
    // a snapshot taken before the write still answers from its own version
    let a = answer::answer(&old, &query(QueryMode::Model, 0.0), 100, &Cancel::new()).unwrap();
    assert_eq!(a.model_version, 2);
    let b = registry
        .query("arm", query(QueryMode::Model, 0.0))
        .await
        .unwrap();
    assert_eq!(b.model_version, 3);

    // max_samples = 60: the oldest go, here and in the store
    let env = registry
        .append("arm".into(), samples(30, 1.0))
        .await
        .unwrap();
    assert_eq!((env.model_version, env.model.len()), (4, 60));
    assert_eq!(env.model.configurations()[0], old.model.configurations()[5]);
    assert_eq!(registry.store.sample_count("arm").unwrap(), 60);

    let mut refit = samples(3, 2.0);
    refit.refit = true;
    let env = registry.append("arm".into(), refit).await.unwrap();
    assert_eq!((env.model_version, env.model.len()), (5, 60));

    registry.delete("arm".into()).await.unwrap();
    assert!(registry.get("arm").is_none());
    assert!(registry.store.load("arm").unwrap().is_none());
    assert!(matches!(
        registry.delete("arm".into()).await,
        Err(RegistryError::NotFound(_))
    ));
    let (env, created) = registry.put("arm".into(), spec(0)).await.unwrap();
    assert!(created && env.model_version == 1 && env.model.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_serves_the_same_versions_and_answers() {
    let dir = tempfile::tempdir().unwrap();
    let before = {
        let registry = open(dir.path());
        registry.put("a".into(), spec(40)).await.unwrap();
        registry.put("b".into(), spec(2)).await.unwrap();
        registry.append("a".into(), samples(7, 0.5)).await.unwrap();
        let mut refit = samples(4, -1.0);
        refit.refit = true;
        registry.append("b".into(), refit).await.unwrap();
        let mut answers = vec![];
        for name in ["a", "b"] {
            answers.push(
                registry
                    .query(name, query(QueryMode::Model, 0.0))
                    .await
                    .unwrap(),
            );
        }
        answers
    };
    let registry = open(dir.path());
    assert_eq!(registry.list().len(), 2);
    for (name, old) in ["a", "b"].into_iter().zip(before) {
        let new = registry
            .query(name, query(QueryMode::Model, 0.0))
            .await
            .unwrap();
        // the segments are replayed: the same model bit for bit
        assert_eq!(new, old, "{name}");
    }
    assert_eq!(registry.get("a").unwrap().model.len(), 47);
    assert_eq!(registry.get("b").unwrap().model.len(), 6);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_samples_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    registry.put("arm".into(), spec(20)).await.unwrap();
    let mut bad = vec![
        samples(0, 0.0),
        samples(2, 0.0),
        samples(2, 0.0),
        samples(2, 0.0),
    ];
    bad[1].distances.pop();
    bad[2].configurations[1] = vec![0.0];
    bad[3].distances[0] = f64::NAN;
    for request in bad {
        let e = registry.append("arm".into(), request).await.unwrap_err();
        assert!(matches!(e, RegistryError::InvalidSamples(_)), "{e:?}");
    }
    let big = samples(10_001, 0.0);
    assert!(matches!(
        registry.append("arm".into(), big).await,
        Err(RegistryError::BatchTooLarge { .. })
    ));
    assert!(matches!(
        registry.append("nope".into(), samples(1, 0.0)).await,
        Err(RegistryError::NotFound(_))
    ));
    assert!(matches!(
        registry.put("bad/name".into(), spec(1)).await,
        Err(RegistryError::InvalidName(_))
    ));
    let env = registry.get("arm").unwrap();
    assert_eq!((env.model_version, env.model.len()), (1, 20));
    assert_eq!(registry.store.sample_count("arm").unwrap(), 20);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hybrid_sends_uncertain_configurations_to_the_oracle() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    registry.put("arm".into(), spec(40)).await.unwrap();
    let env = registry.get("arm").unwrap();
    let model = answer::answer(&env, &query(QueryMode::Model, 0.0), 100, &Cancel::new()).unwrap();
    // a threshold between the lower bounds splits the batch exactly where the model says
    let mut bounds = model.lower_bound.clone();
    bounds.sort_by(f64::total_cmp);
    let threshold = 0.5 * (bounds[12] + bounds[13]);
    let hybrid = answer::answer(
        &env,
        &query(QueryMode::Hybrid, threshold),
        100,
        &Cancel::new(),
    )
    .unwrap();
    let reading_std = 0.02 / 2.0;
    for i in 0..grid().len() {
        if model.lower_bound[i] >= threshold {
            assert_eq!(hybrid.source[i], Source::Model);
            assert_eq!(hybrid.distance[i], model.distance[i]);
            assert_eq!(
                hybrid.gradient.as_ref().unwrap()[i],
                model.gradient.as_ref().unwrap()[i]
            );
        } else {
            assert_eq!(hybrid.source[i], Source::Oracle);
            let truth = env.runtime.scene.signed_distance(&grid()[i]);
            assert!((hybrid.distance[i] - truth).abs() < 0.06);
            approx::assert_relative_eq!(hybrid.std[i], reading_std);
            let g = env.runtime.scene.signed_distance_gradient(&grid()[i]).1;
            assert_eq!(hybrid.gradient.as_ref().unwrap()[i], g);
        }
    }
    assert_eq!(
        hybrid
            .source
            .iter()
            .filter(|s| **s == Source::Oracle)
            .count(),
        13
    );
    let exact = answer::answer(&env, &query(QueryMode::Exact, 0.0), 100, &Cancel::new()).unwrap();
    assert!(exact.std.iter().all(|s| *s == 0.0));
    assert_eq!(
        exact.distance[3],
        env.runtime.scene.signed_distance(&grid()[3])
    );
    let oracle = answer::answer(&env, &query(QueryMode::Oracle, 0.0), 100, &Cancel::new()).unwrap();
    assert!(oracle.source.iter().all(|s| *s == Source::Oracle));
    assert!(matches!(
        answer::answer(&env, &query(QueryMode::Model, 0.0), 10, &Cancel::new()),
        Err(RegistryError::BatchTooLarge { got: 25, max: 10 })
    ));
    let mut q = query(QueryMode::Model, 0.0);
    q.confidence = 1.0;
    assert!(matches!(
        answer::answer(&env, &q, 100, &Cancel::new()),
        Err(RegistryError::InvalidArgument(_))
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slices_do_not_change_answers_and_a_cancelled_query_stops() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    registry.put("arm".into(), spec(40)).await.unwrap();
    let env = registry.get("arm").unwrap();
    // more than two slices, and a last one that is not full
    let n = 2 * answer::QUERY_SLICE + 37;
    let configurations: Vec<Vec<f64>> = (0..n)
        .map(|i| vec![-3.0 + 6.0 * i as f64 / n as f64, 1.1 - 0.003 * i as f64])
        .collect();
    for mode in [QueryMode::Model, QueryMode::Exact] {
        let mut whole = query(mode, 0.0);
        whole.configurations = configurations.clone();
        let all = answer::answer(&env, &whole, 10_000, &Cancel::new()).unwrap();
        assert_eq!(all.distance.len(), n);
        for (i, q) in configurations.iter().enumerate().step_by(53) {
            let mut one = query(mode, 0.0);
            one.configurations = vec![q.clone()];
            let single = answer::answer(&env, &one, 10_000, &Cancel::new()).unwrap();
            assert_eq!(
                single.distance[0].to_bits(),
                all.distance[i].to_bits(),
                "{mode} {i}"
            );
            // the standard deviation comes from a triangular solve over the rows of a chunk,
            // whose rounding depends on the chunk (as it did before slicing)
            approx::assert_relative_eq!(single.std[0], all.std[i], max_relative = 1e-12);
            approx::assert_relative_eq!(
                single.lower_bound[0],
                all.lower_bound[i],
                max_relative = 1e-12,
                epsilon = 1e-12
            );
            let (g1, g) = (
                &single.lower_bound_gradient.as_ref().unwrap()[0],
                &all.lower_bound_gradient.as_ref().unwrap()[i],
            );
            for (a, b) in g1.iter().zip(g) {
                approx::assert_relative_eq!(*a, *b, max_relative = 1e-9, epsilon = 1e-12);
            }
        }
    }
    let cancel = Cancel::new();
    cancel.cancel();
    let mut big = query(QueryMode::Model, 0.0);
    big.configurations = configurations;
    assert!(matches!(
        answer::answer(&env, &big, 10_000, &cancel),
        Err(RegistryError::TimedOut)
    ));
}

#[test]
fn names_and_timestamps() {
    for good in ["a", "A-b_c.9", &"x".repeat(64)] {
        assert!(validate_name(good).is_ok(), "{good}");
    }
    for bad in ["", "a/b", "a b", "é", &"x".repeat(65)] {
        assert!(validate_name(bad).is_err(), "{bad}");
    }
    assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
    assert_eq!(rfc3339(951_782_400_123), "2000-02-29T00:00:00.123Z");
    assert_eq!(rfc3339(1_796_000_000_000), "2026-11-30T00:53:20.000Z");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_writes_to_one_environment_are_serialised() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    registry.put("a".into(), spec(10)).await.unwrap();
    registry.put("b".into(), spec(10)).await.unwrap();
    let mut tasks = vec![];
    for i in 0..12 {
        let registry = registry.clone();
        let name = if i % 3 == 0 { "b" } else { "a" };
        tasks.push(tokio::spawn(async move {
            let env = registry
                .append(name.into(), samples(2, 0.05 * i as f64))
                .await
                .unwrap();
            (name, env.model_version, env.model.len())
        }));
    }
    let mut versions: HashMap<&str, Vec<(u64, usize)>> = HashMap::new();
    for t in tasks {
        let (name, version, len) = t.await.unwrap();
        versions.entry(name).or_default().push((version, len));
    }
    for (name, writes) in [("a", 8), ("b", 4)] {
        let mut seen = versions.remove(name).unwrap();
        seen.sort();
        // every write saw the one before it: versions 2..=writes+1, two samples more each
        let expected: Vec<(u64, usize)> = (0..writes)
            .map(|k| (k as u64 + 2, 10 + 2 * (k + 1)))
            .collect();
        assert_eq!(seen, expected, "{name}");
        assert_eq!(registry.store.sample_count(name).unwrap(), 10 + 2 * writes);
        let stored = registry.store.load(name).unwrap().unwrap();
        assert_eq!(stored.record.model_version, writes as u64 + 1);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learned_readings_are_the_answers_with_their_reading_counts() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    let mut learning = spec(30);
    learning["model"]["learn_from_oracle"] = json!(true);
    learning["model"]["learn_interval_ms"] = json!(10);
    let (created, _) = registry.put("arm".into(), learning).await.unwrap();
    let answer = registry
        .query("arm", query(QueryMode::Hybrid, 100.0))
        .await
        .unwrap();
    assert!(answer.source.iter().all(|s| *s == Source::Oracle));
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let env = loop {
        let env = registry.get("arm").unwrap();
        if env.model_version == 2 {
            break env;
        }
        assert!(std::time::Instant::now() < deadline, "never learned");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    assert_eq!(env.model.len(), 55);
    assert_eq!(&env.model.distances()[30..], &answer.distance[..]);
    assert_eq!(&env.model.configurations()[30..], &grid()[..]);
    assert_eq!(env.state().samples_from_queries, 25);
    let Model::Gp(gp) = &*env.model else {
        panic!("a GP")
    };
    assert!(gp.readings()[..30].iter().all(|r| *r == 1));
    assert!(
        gp.readings()[30..].iter().all(|r| *r == 4),
        "oracle_samples 4"
    );
    // the learned samples stay out of the calibration: it is the one fitted at creation
    let Model::Gp(created) = &*created.model else {
        panic!("a GP")
    };
    assert_eq!(gp.calibration(), created.calibration());
    let first = registry.get("arm").unwrap();
    let reopened = open(dir.path());
    let back = reopened.get("arm").unwrap();
    assert_eq!(back.model.distances(), first.model.distances());
    let probe = grid();
    assert_eq!(
        back.model.predict(&probe, 0.95).unwrap(),
        first.model.predict(&probe, 0.95).unwrap()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn active_training_keeps_the_chosen_samples_out_of_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let registry = open(dir.path());
    let mut active = spec(50);
    active["training"]["strategy"] = json!("active");
    let (env, _) = registry.put("arm".into(), active).await.unwrap();
    assert_eq!(env.model.len(), 50);
    let chosen = env.ledger.count(store::SampleOrigin::Active);
    assert_eq!(
        chosen, 16,
        "four batches of 7 or 8, half chosen (rounded up)"
    );
    assert_eq!(env.ledger.count(store::SampleOrigin::Uniform), 34);
    let again = open(tempfile::tempdir().unwrap().path());
    let mut active = spec(50);
    active["training"]["strategy"] = json!("active");
    let (twin, _) = again.put("arm".into(), active).await.unwrap();
    assert_eq!(twin.model.configurations(), env.model.configurations());
    assert_eq!(twin.model.distances(), env.model.distances());
}
