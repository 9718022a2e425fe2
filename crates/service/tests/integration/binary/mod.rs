//! The msgpack batch encoding against the real server: JSON and msgpack answers carry the
//! same f64 bits in every mode, for every model kind; msgpack uploads; negotiation by
//! `Content-Type` and `Accept` (415, 406, JSON by default); malformed and invalid msgpack get
//! JSON errors (400, 422, 413), never a 5xx; gzip both ways around msgpack.

mod wire;

use crate::support::*;
use clearance_api::binary::{Binary, MSGPACK};
use clearance_api::query::{QueryAnswer, QueryMode, QueryRequest, SamplesRequest};
use clearance_api::state::EnvironmentState;
use flate2::read::GzDecoder;
use serde_json::{json, Value};
use std::io::Read;
use wire::*;

#[test]
fn json_and_msgpack_answers_are_the_same_bits_in_every_mode_and_kind() {
    let app = TestApp::start();
    for (kind, spec) in quick_specs_of_every_kind() {
        // two environments of one spec: the simulated sensor's readings are a function of
        // its seed and the order of calls, so both see the same readings in every mode
        let (a, b) = (format!("{kind}-json"), format!("{kind}-msgpack"));
        app.create_env(&a, &spec(3, 40));
        app.create_env(&b, &spec(3, 40));
        for mode in QueryMode::ALL {
            let request = QueryRequest::new(grid(50, 3))
                .mode(mode)
                .threshold(0.3)
                .gradient(true);
            let json_body = serde_json::to_vec(&request).unwrap();
            let j = send(
                &app,
                &format!("/v1/environments/{a}/query"),
                &[JSON_CT],
                &json_body,
            );
            j.expect(200, "application/json");
            let m = send(
                &app,
                &format!("/v1/environments/{b}/query"),
                &[MP, ACCEPT_MP],
                &request.to_msgpack().unwrap(),
            );
            m.expect(200, MSGPACK);
            assert!(m.header("vary").is_some_and(|v| v.contains("accept")));
            let answer = QueryAnswer::from_msgpack(&m.body).expect("a msgpack answer");
            assert_same_bits(&j.text(), &answer, &format!("{kind} {mode}"));
            if mode == QueryMode::Hybrid {
                assert!(answer.source.iter().any(|s| s.as_str() == "oracle"));
                assert!(answer.source.iter().any(|s| s.as_str() == "model"));
            }
            // smaller than the JSON (by half for full-precision numbers; `exact` answers a
            // std of 0.0, short in JSON)
            assert!(
                m.body.len() < j.body.len(),
                "{} vs {}",
                m.body.len(),
                j.body.len()
            );
        }
    }
}

#[test]
fn negotiation_by_content_type_and_accept() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(2, 20));
    let path = "/v1/environments/e/query";
    let request = QueryRequest::new(grid(4, 2)).gradient(true);
    let (json_body, mp_body) = (
        serde_json::to_vec(&request).unwrap(),
        request.to_msgpack().unwrap(),
    );
    // JSON by default, for */* and for JSON; msgpack for a JSON request that asks for it
    let plain = send(&app, path, &[JSON_CT], &json_body);
    plain.expect(200, "application/json");
    for accept in [
        "*/*",
        "application/json",
        "application/*",
        "text/html, */*;q=0.1",
    ] {
        send(&app, path, &[JSON_CT, ("accept", accept)], &json_body)
            .expect(200, "application/json");
        send(&app, path, &[MP, ("accept", accept)], &mp_body).expect(200, "application/json");
    }
    send(&app, path, &[MP], &mp_body).expect(200, "application/json");
    for accept in [
        "application/msgpack",
        "application/x-msgpack",
        "application/vnd.msgpack, application/json;q=0.5",
    ] {
        let r = send(&app, path, &[JSON_CT, ("accept", accept)], &json_body);
        r.expect(200, MSGPACK);
        let answer = QueryAnswer::from_msgpack(&r.body).unwrap();
        assert_same_bits(&plain.text(), &answer, accept);
    }
    // the other content types of msgpack are read too
    for ct in [
        "application/x-msgpack",
        "application/vnd.msgpack; charset=binary",
    ] {
        send(&app, path, &[("content-type", ct), ACCEPT_MP], &mp_body).expect(200, MSGPACK);
    }
    // 415 for another content type or none, 406 for an Accept of neither: JSON errors
    let r = send(&app, path, &[("content-type", "text/plain")], &mp_body);
    assert_eq!(r.error(415), "unsupported_media_type");
    assert!(r.text().contains("application/msgpack"), "{}", r.text());
    assert_eq!(
        send(&app, path, &[], &mp_body).error(415),
        "unsupported_media_type"
    );
    for accept in ["text/html", "application/json;q=0, application/msgpack;q=0"] {
        let r = send(&app, path, &[MP, ("accept", accept)], &mp_body);
        assert_eq!(r.error(406), "not_acceptable", "{accept}");
    }
    let r = send(
        &app,
        "/v1/environments/e/samples",
        &[MP, ("accept", "text/csv")],
        &[],
    );
    assert_eq!(r.error(406), "not_acceptable");
    // nothing was stored by the refused upload
    assert_eq!(app.get_env("e").json()["samples"], json!(20));
}

#[test]
fn msgpack_uploads_answer_the_state() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(2, 10));
    let samples = SamplesRequest {
        configurations: grid(5, 2),
        distances: vec![1.0, 0.75, 0.5, 0.4, 0.25],
        refit: false,
    };
    let r = send(
        &app,
        "/v1/environments/e/samples",
        &[MP, ACCEPT_MP],
        &samples.to_msgpack().unwrap(),
    );
    r.expect(200, MSGPACK);
    let state = EnvironmentState::from_msgpack(&r.body).expect("a msgpack state");
    assert_eq!((state.samples, state.model_version), (15, 2));
    let got: EnvironmentState = serde_json::from_value(app.get_env("e").json()).unwrap();
    assert_eq!(got, state);
    // a msgpack upload with a JSON answer
    let r = send(
        &app,
        "/v1/environments/e/samples",
        &[MP],
        &samples.to_msgpack().unwrap(),
    );
    r.expect(200, "application/json");
    assert_eq!(
        serde_json::from_slice::<Value>(&r.body).unwrap()["samples"],
        json!(20)
    );
    // with an Idempotency-Key: the retry is answered (from the stored JSON answer) and the
    // samples are added once
    let keyed = [MP, ACCEPT_MP, ("idempotency-key", "binary-upload-1")];
    let body = samples.to_msgpack().unwrap();
    send(&app, "/v1/environments/e/samples", &keyed, &body).expect(200, MSGPACK);
    let again = send(&app, "/v1/environments/e/samples", &keyed, &body);
    assert_eq!(again.status, 200, "{}", again.text());
    assert_eq!(app.get_env("e").json()["samples"], json!(25));
    // a msgpack query pinned to a version: answered by it while held, else 409
    let pinned = QueryRequest::new(grid(3, 2)).model_version(Some(3));
    let body = pinned.to_msgpack().unwrap();
    let r = send(&app, "/v1/environments/e/query", &[MP, ACCEPT_MP], &body);
    r.expect(200, MSGPACK);
    assert_eq!(QueryAnswer::from_msgpack(&r.body).unwrap().model_version, 3);
    let gone = QueryRequest::new(grid(3, 2)).model_version(Some(99));
    let body = gone.to_msgpack().unwrap();
    let r = send(&app, "/v1/environments/e/query", &[MP], &body);
    assert_eq!(r.error(409), "version_gone");
}

#[test]
fn bad_msgpack_gets_json_errors_and_never_a_5xx() {
    let app = TestApp::start_with(
        AppOptions::default()
            .arg("--max-batch", 8)
            .arg("--body-limit", 4096),
    );
    app.create_env("e", &quick_spec(2, 10));
    let query = "/v1/environments/e/query";
    let samples = "/v1/environments/e/samples";
    let good = QueryRequest::new(grid(2, 2)).to_msgpack().unwrap();
    let mut trailing = good.clone();
    trailing.push(0xc0);
    let msgpack = |v: Value| rmp_serde::to_vec_named(&v).unwrap();
    let cases: Vec<(&str, Vec<u8>, u16, &str)> = vec![
        (
            query,
            good[..good.len() - 5].to_vec(),
            400,
            "malformed_body",
        ),
        (query, trailing, 400, "malformed_body"),
        (query, vec![0xc1], 400, "malformed_body"),
        (query, vec![], 400, "malformed_body"),
        // a JSON body sent as msgpack: '{' is the msgpack number 123, then bytes after it
        (
            query,
            b"{\"configurations\": [[0, 0]]}".to_vec(),
            400,
            "malformed_body",
        ),
        // a mode is a name, never a variant's index
        (
            query,
            msgpack(json!({"configurations": [[0.0, 0.0]], "mode": 1})),
            422,
            "invalid_body",
        ),
        // map keys are strings, as in JSON: a bin key is refused
        (query, bin_keyed_query(), 422, "invalid_body"),
        (query, msgpack(json!([1, 2])), 422, "invalid_body"),
        (
            query,
            msgpack(json!({"configurations": [[0.0, 0.0]], "x": 1})),
            422,
            "invalid_body",
        ),
        (
            query,
            msgpack(json!({"configurations": {"shape": [2, 2], "data": []}})),
            422,
            "invalid_body",
        ),
        (
            query,
            msgpack(json!({"configurations": [[0.0, 0.0]], "mode": "fast"})),
            422,
            "invalid_body",
        ),
        (
            query,
            msgpack(json!({"configurations": [[0.0]]})),
            422,
            "invalid_configuration",
        ),
        (
            query,
            msgpack(json!({"configurations": []})),
            422,
            "invalid_configuration",
        ),
        (
            query,
            QueryRequest::new(vec![vec![f64::NAN, 0.0]])
                .to_msgpack()
                .unwrap(),
            422,
            "invalid_configuration",
        ),
        (
            query,
            QueryRequest::new(vec![vec![f64::INFINITY, 0.0]])
                .to_msgpack()
                .unwrap(),
            422,
            "invalid_configuration",
        ),
        (
            query,
            QueryRequest::new(grid(1, 2))
                .threshold(f64::NAN)
                .to_msgpack()
                .unwrap(),
            422,
            "invalid_argument",
        ),
        (
            query,
            QueryRequest::new(grid(1, 2))
                .confidence(f64::NAN)
                .to_msgpack()
                .unwrap(),
            422,
            "invalid_argument",
        ),
        (
            query,
            QueryRequest::new(grid(9, 2)).to_msgpack().unwrap(),
            413,
            "batch_too_large",
        ),
        (
            query,
            QueryRequest::new(grid(300, 2)).to_msgpack().unwrap(),
            413,
            "body_too_large",
        ),
        (
            query,
            msgpack(json!({"configurations": {"shape": [1_000_000_000u64, 0], "data": []}})),
            413,
            "batch_too_large",
        ),
        (
            samples,
            SamplesRequest {
                configurations: grid(2, 2),
                distances: vec![1.0],
                refit: false,
            }
            .to_msgpack()
            .unwrap(),
            422,
            "invalid_samples",
        ),
        (
            samples,
            SamplesRequest {
                configurations: grid(1, 2),
                distances: vec![f64::NAN],
                refit: false,
            }
            .to_msgpack()
            .unwrap(),
            422,
            "invalid_samples",
        ),
        (samples, vec![0x81, 0xa1], 400, "malformed_body"),
    ];
    for (path, body, status, code) in cases {
        let r = send(&app, path, &[MP, ACCEPT_MP], &body);
        assert_eq!(r.error(status), code, "{path} {body:?}: {}", r.text());
    }
    // no bad upload was stored
    assert_eq!(app.get_env("e").json()["samples"], json!(10));
}

/// `{"configurations": [[0.0, 0.0]]}` in msgpack with its key written as `bin`.
fn bin_keyed_query() -> Vec<u8> {
    let mut body = vec![0x81, 0xc4, 14];
    body.extend(b"configurations");
    body.extend(rmp_serde::to_vec(&vec![vec![0.0f64, 0.0]]).unwrap());
    body
}

#[test]
fn gzip_around_msgpack_both_ways() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(3, 20));
    let path = "/v1/environments/e/query";
    let request = QueryRequest::new(grid(200, 3)).gradient(true);
    let body = request.to_msgpack().unwrap();
    let plain = send(&app, path, &[MP, ACCEPT_MP], &body);
    plain.expect(200, MSGPACK);
    assert_eq!(plain.header("content-encoding"), None);
    let zipped = send(
        &app,
        path,
        &[
            MP,
            ACCEPT_MP,
            ("content-encoding", "gzip"),
            ("accept-encoding", "gzip"),
        ],
        &gzip(&body),
    );
    zipped.expect(200, MSGPACK);
    assert_eq!(zipped.header("content-encoding"), Some("gzip"));
    let mut decoded = vec![];
    GzDecoder::new(&zipped.body[..])
        .read_to_end(&mut decoded)
        .expect("a gzip answer");
    assert_eq!(decoded, plain.body, "the same bytes once decoded");
    let answer = QueryAnswer::from_msgpack(&decoded).unwrap();
    assert_eq!(answer.distance.len(), 200);
    // a corrupt gzip msgpack body is the gzip error, in JSON
    let r = send(&app, path, &[MP, ("content-encoding", "gzip")], &body);
    assert_eq!(r.error(400), "invalid_encoding");
}

#[test]
fn self_distance_travels_in_msgpack() {
    let app = TestApp::start();
    app.create_env("slider", &crate::spatial::slider_spec(0));
    let request = QueryRequest::new(crate::spatial::configurations_in_limits(5, 13))
        .mode(QueryMode::Exact)
        .self_distance(true);
    let path = "/v1/environments/slider/query";
    let j = send(
        &app,
        path,
        &[JSON_CT],
        &serde_json::to_vec(&request).unwrap(),
    );
    j.expect(200, "application/json");
    let m = send(&app, path, &[MP, ACCEPT_MP], &request.to_msgpack().unwrap());
    m.expect(200, MSGPACK);
    let answer = QueryAnswer::from_msgpack(&m.body).expect("a msgpack answer");
    let own = answer
        .self_distance
        .expect("self_distance in the msgpack answer");
    assert_eq!(bits(own), bits(json_numbers(&j.text(), "self_distance")));
}

#[test]
fn the_contract_documents_the_msgpack_media_types() {
    let doc = crate::contract::openapi();
    for (path, request, answer) in [
        (
            "/v1/environments/{name}/query",
            "QueryRequestMsgpack",
            "QueryAnswerMsgpack",
        ),
        (
            "/v1/environments/{name}/samples",
            "SamplesRequestMsgpack",
            "EnvironmentState",
        ),
    ] {
        let op = &doc["paths"][path]["post"];
        let body = &op["requestBody"]["content"];
        let ok = &op["responses"]["200"]["content"];
        assert_eq!(
            body["application/msgpack"]["schema"]["$ref"],
            json!(format!("#/components/schemas/{request}")),
            "{path}"
        );
        assert_eq!(
            ok["application/msgpack"]["schema"]["$ref"],
            json!(format!("#/components/schemas/{answer}")),
            "{path}"
        );
        assert!(body.get("application/json").is_some() && ok.get("application/json").is_some());
        assert_eq!(
            op["responses"]["406"]["$ref"],
            json!("#/components/responses/NotAcceptable")
        );
    }
    let tensor = &doc["components"]["schemas"]["Tensor"];
    assert_eq!(tensor["required"], json!(["shape", "data"]));
    let codes = doc["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]
        ["description"]
        .as_str()
        .unwrap();
    for code in ["malformed_body", "not_acceptable"] {
        assert!(codes.contains(code), "{code} is not documented");
    }
}
