use super::*;

fn bits(rows: &[Vec<f64>]) -> Vec<u64> {
    rows.iter().flatten().map(|v| v.to_bits()).collect()
}

#[test]
fn media_types() {
    assert!(is_msgpack("application/msgpack"));
    assert!(is_msgpack("Application/X-MsgPack; charset=binary"));
    assert!(is_msgpack("application/vnd.msgpack"));
    assert!(!is_msgpack("application/json"));
    assert!(!is_msgpack("application/msgpackx"));
}

#[test]
fn query_requests_round_trip() {
    let request = QueryRequest::new(vec![vec![0.1, -2.5, 1e-300], vec![3.0, 0.0, -0.0]])
        .mode(QueryMode::Oracle)
        .confidence(0.9)
        .threshold(0.25)
        .oracle_samples(7)
        .gradient(true)
        .model_version(Some(3));
    let back = QueryRequest::from_msgpack(&request.to_msgpack().unwrap()).unwrap();
    assert_eq!(back, request);
    assert_eq!(bits(&back.configurations), bits(&request.configurations));
    // NaN survives (the service's validation refuses it, as for any non-finite angle)
    let nan = QueryRequest::new(vec![vec![f64::NAN]]);
    let back = QueryRequest::from_msgpack(&nan.to_msgpack().unwrap()).unwrap();
    assert!(back.configurations[0][0].is_nan());
}

#[test]
fn defaults_are_the_jsons() {
    #[derive(Serialize)]
    struct Minimal {
        configurations: Vec<Vec<f64>>,
    }
    let bytes = encode(&Minimal {
        configurations: vec![vec![1.0, 2.0]],
    })
    .unwrap();
    assert_eq!(
        QueryRequest::from_msgpack(&bytes).unwrap(),
        QueryRequest::new(vec![vec![1.0, 2.0]])
    );
}

#[test]
fn answers_round_trip_bit_for_bit() {
    let answer = QueryAnswer {
        model_version: 4,
        distance: vec![1.0 / 3.0, -0.0],
        std: vec![0.1, 0.0],
        lower_bound: vec![0.2, f64::MIN_POSITIVE],
        source: vec![Source::Model, Source::Oracle],
        gradient: Some(vec![vec![0.5, 0.25], vec![1e-310, -7.0]]),
        lower_bound_gradient: Some(vec![vec![0.4, 0.2], vec![1e-310, -7.0]]),
        self_distance: Some(vec![0.25, -0.01]),
    };
    let bytes = answer.to_msgpack().unwrap();
    let back = QueryAnswer::from_msgpack(&bytes).unwrap();
    assert_eq!(back, answer);
    assert_eq!(
        bits(back.gradient.as_deref().unwrap()),
        bits(answer.gradient.as_deref().unwrap())
    );
    assert_eq!(back.distance[1].to_bits(), (-0.0f64).to_bits());
    // without gradients the keys are absent
    let plain = QueryAnswer {
        gradient: None,
        lower_bound_gradient: None,
        self_distance: None,
        ..answer
    };
    let map: std::collections::BTreeMap<String, serde::de::IgnoredAny> =
        rmp_serde::from_slice(&plain.to_msgpack().unwrap()).unwrap();
    let keys: Vec<&String> = map.keys().collect();
    assert_eq!(
        keys,
        ["distance", "lower_bound", "model_version", "source", "std"]
    );
}

#[test]
fn samples_round_trip() {
    let samples = SamplesRequest {
        configurations: vec![vec![0.1, 0.2], vec![0.3, 0.4]],
        distances: vec![1.5, 2.5],
        refit: true,
    };
    let back = SamplesRequest::from_msgpack(&samples.to_msgpack().unwrap()).unwrap();
    assert_eq!(back, samples);
}

#[test]
fn the_state_round_trips() {
    let json = r#"{"name": "e", "dof": 2, "model_version": 1, "samples": 0, "kind": "gp",
        "kernel": "fk", "hyperparameters": {"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.1,
        "mean": 1.0}, "oracle": "simulated", "max_samples": 10, "calibrated": false,
        "created_at": "2026-01-01T00:00:00.000Z", "updated_at": "2026-01-01T00:00:00.000Z",
        "spec": {"robot": {"links": [{"length": 1.0, "width": 0.2}]}}}"#;
    let state: EnvironmentState = serde_json::from_str(json).unwrap();
    let back = EnvironmentState::from_msgpack(&state.to_msgpack().unwrap()).unwrap();
    assert_eq!(back, state);
}

#[test]
fn malformed_and_invalid_bodies_are_told_apart() {
    let good = QueryRequest::new(vec![vec![1.0, 2.0]])
        .to_msgpack()
        .unwrap();
    let malformed = |bytes: &[u8]| {
        assert!(
            matches!(
                QueryRequest::from_msgpack(bytes),
                Err(DecodeError::Malformed(_))
            ),
            "{bytes:?}: {:?}",
            QueryRequest::from_msgpack(bytes)
        )
    };
    let invalid = |bytes: &[u8], says: &str| match QueryRequest::from_msgpack(bytes) {
        Err(DecodeError::Invalid(m)) => assert!(m.contains(says), "{m} should say {says}"),
        other => panic!("{bytes:?}: {other:?}"),
    };
    malformed(&good[..good.len() - 3]); // truncated
    malformed(&[]);
    malformed(&[0xc1]); // the reserved marker
    malformed(&[0x81, 0xc1]);
    let mut trailing = good.clone();
    trailing.push(0x00);
    malformed(&trailing);
    invalid(
        &rmp_serde::to_vec(&[1, 2]).unwrap(),
        "must be a msgpack map",
    );
    invalid(&rmp_serde::to_vec(&5).unwrap(), "must be a msgpack map");
    #[derive(Serialize)]
    struct Extra {
        configurations: Vec<Vec<f64>>,
        x: u8,
    }
    let extra = encode(&Extra {
        configurations: vec![vec![1.0]],
        x: 1,
    })
    .unwrap();
    invalid(&extra, "unknown field");
    invalid(
        &encode(&serde_json::json!({"mode": "model"})).unwrap(),
        "configurations",
    );
    invalid(
        &encode(&serde_json::json!({"configurations": [[1.0]], "mode": "fast"})).unwrap(),
        "fast",
    );
    invalid(
        &encode(&serde_json::json!({"configurations": "x"})).unwrap(),
        "tensor",
    );
    invalid(
        &encode(&serde_json::json!({"configurations": [[1.0]], "oracle_samples": -1})).unwrap(),
        "",
    );
}
