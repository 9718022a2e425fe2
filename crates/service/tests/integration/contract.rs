//! `proto/openapi.yaml` against the code: its paths and methods equal the server's routes,
//! its examples are valid against its own schemas and are accepted by the real server, and
//! the real server's answers (successes and errors) match the documented schemas and status
//! codes. The schema checker below implements the part of JSON Schema 2020-12 the document
//! uses: `$ref`, `type` (one or a list), `properties`, `required`, `additionalProperties`,
//! `items`, `oneOf` / `anyOf` / `allOf`, `enum`, `const`, numeric bounds (3.1 style exclusive
//! bounds), `minItems` / `maxItems`, `minLength` / `maxLength`, `pattern` (anchored character
//! classes with quantifiers) and `format: date-time`.

use crate::support::*;
use serde_json::{json, Map, Value};
use std::collections::BTreeSet;

/// The OpenAPI document as JSON.
pub fn openapi() -> Value {
    let path = crate::support::repo_root().join("proto/openapi.yaml");
    let text = std::fs::read_to_string(&path).expect("proto/openapi.yaml");
    let mut docs = yaml_documents(&text, "proto/openapi.yaml");
    assert_eq!(docs.len(), 1, "proto/openapi.yaml holds one document");
    docs.remove(0)
}

/// The (METHOD, path) pairs the document describes.
fn documented_routes(doc: &Value) -> BTreeSet<(String, String)> {
    let mut out = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for method in ["get", "put", "post", "delete", "patch", "head", "options"] {
            if item.get(method).is_some() {
                out.insert((method.to_uppercase(), path.clone()));
            }
        }
    }
    out
}

/// The routes of the server.
fn server_routes() -> BTreeSet<(String, String)> {
    clearance::server::ROUTES
        .iter()
        .map(|(m, p)| (m.to_uppercase(), p.to_string()))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The schema checker

/// Resolves a local `$ref` (`#/components/...`).
fn resolve<'a>(doc: &'a Value, reference: &str) -> &'a Value {
    let pointer = reference
        .strip_prefix('#')
        .unwrap_or_else(|| panic!("only local refs: {reference}"));
    doc.pointer(pointer)
        .unwrap_or_else(|| panic!("dangling $ref {reference}"))
}

fn type_matches(t: &str, v: &Value) -> bool {
    match t {
        "null" => v.is_null(),
        "boolean" => v.is_boolean(),
        "string" => v.is_string(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64() || v.as_f64().is_some_and(|x| x.fract() == 0.0),
        "array" => v.is_array(),
        "object" => v.is_object(),
        other => panic!("unknown type {other} in the schema"),
    }
}

/// Errors of `value` against `schema`, each with its JSON path.
pub fn check(doc: &Value, schema: &Value, value: &Value, at: &str) -> Vec<String> {
    let mut errors = vec![];
    check_into(doc, schema, value, at, &mut errors);
    errors
}

fn check_into(doc: &Value, schema: &Value, value: &Value, at: &str, errors: &mut Vec<String>) {
    let Some(s) = schema.as_object() else {
        if schema == &Value::Bool(false) {
            errors.push(format!("{at}: nothing allowed here"));
        }
        return;
    };
    if let Some(r) = s.get("$ref").and_then(Value::as_str) {
        check_into(doc, resolve(doc, r), value, at, errors);
    }
    if let Some(all) = s.get("allOf").and_then(Value::as_array) {
        for sub in all {
            check_into(doc, sub, value, at, errors);
        }
    }
    if let Some(any) = s.get("anyOf").and_then(Value::as_array) {
        if !any.iter().any(|sub| check(doc, sub, value, at).is_empty()) {
            errors.push(format!("{at}: matches none of anyOf: {value}"));
        }
    }
    if let Some(one) = s.get("oneOf").and_then(Value::as_array) {
        let results: Vec<Vec<String>> = one.iter().map(|sub| check(doc, sub, value, at)).collect();
        let n = results.iter().filter(|r| r.is_empty()).count();
        if n != 1 {
            errors.push(format!(
                "{at}: matches {n} of oneOf (want 1): {value}; {:?}",
                results
            ));
        }
    }
    if let Some(c) = s.get("const") {
        if c != value {
            errors.push(format!("{at}: {value} != const {c}"));
        }
    }
    if let Some(e) = s.get("enum").and_then(Value::as_array) {
        if !e.contains(value) {
            errors.push(format!("{at}: {value} not in enum {e:?}"));
        }
    }
    if let Some(t) = s.get("type") {
        let types: Vec<&str> = match t {
            Value::String(t) => vec![t.as_str()],
            Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
            _ => panic!("bad type {t}"),
        };
        if !types.iter().any(|t| type_matches(t, value)) {
            errors.push(format!("{at}: {value} is not of type {types:?}"));
            return;
        }
    }
    match value {
        Value::Object(o) => check_object(doc, s, o, at, errors),
        Value::Array(a) => {
            let count = a.len() as u64;
            if let Some(min) = s.get("minItems").and_then(Value::as_u64) {
                if count < min {
                    errors.push(format!("{at}: {count} items < minItems {min}"));
                }
            }
            if let Some(max) = s.get("maxItems").and_then(Value::as_u64) {
                if count > max {
                    errors.push(format!("{at}: {count} items > maxItems {max}"));
                }
            }
            if let Some(items) = s.get("items") {
                for (i, v) in a.iter().enumerate() {
                    check_into(doc, items, v, &format!("{at}[{i}]"), errors);
                }
            }
        }
        Value::Number(n) => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            let bound = |k: &str| s.get(k).and_then(Value::as_f64);
            if bound("minimum").is_some_and(|m| x < m) {
                errors.push(format!("{at}: {x} < minimum"));
            }
            if bound("maximum").is_some_and(|m| x > m) {
                errors.push(format!("{at}: {x} > maximum"));
            }
            if bound("exclusiveMinimum").is_some_and(|m| x <= m) {
                errors.push(format!("{at}: {x} <= exclusiveMinimum"));
            }
            if bound("exclusiveMaximum").is_some_and(|m| x >= m) {
                errors.push(format!("{at}: {x} >= exclusiveMaximum"));
            }
        }
        Value::String(text) => {
            let len = text.chars().count() as u64;
            if s.get("minLength")
                .and_then(Value::as_u64)
                .is_some_and(|m| len < m)
            {
                errors.push(format!("{at}: {text:?} shorter than minLength"));
            }
            if s.get("maxLength")
                .and_then(Value::as_u64)
                .is_some_and(|m| len > m)
            {
                errors.push(format!("{at}: {text:?} longer than maxLength"));
            }
            if let Some(p) = s.get("pattern").and_then(Value::as_str) {
                if !pattern_matches(p, text) {
                    errors.push(format!("{at}: {text:?} does not match {p}"));
                }
            }
            if s.get("format").and_then(Value::as_str) == Some("date-time") && !is_date_time(text) {
                errors.push(format!("{at}: {text:?} is not an RFC 3339 date-time"));
            }
        }
        _ => {}
    }
}

fn check_object(
    doc: &Value,
    s: &Map<String, Value>,
    o: &Map<String, Value>,
    at: &str,
    errors: &mut Vec<String>,
) {
    if let Some(required) = s.get("required").and_then(Value::as_array) {
        for key in required.iter().filter_map(Value::as_str) {
            if !o.contains_key(key) {
                errors.push(format!("{at}: required property {key:?} missing"));
            }
        }
    }
    let properties = s.get("properties").and_then(Value::as_object);
    for (key, v) in o {
        let here = format!("{at}.{key}");
        match properties.and_then(|p| p.get(key)) {
            Some(sub) => check_into(doc, sub, v, &here, errors),
            None => match s.get("additionalProperties") {
                Some(Value::Bool(false)) => {
                    errors.push(format!("{here}: property not in the schema"))
                }
                Some(sub @ Value::Object(_)) => check_into(doc, sub, v, &here, errors),
                _ => {}
            },
        }
    }
}

/// A pattern atom: a character set (ranges), and how often it may repeat (min, max).
type Atom = (Vec<(char, char)>, usize, usize);

/// Anchored patterns made of character classes (`[A-Za-z0-9_.-]`) or literal characters,
/// each with an optional `*`, `+`, `?`, `{n}` or `{m,n}`.
fn pattern_matches(pattern: &str, text: &str) -> bool {
    let p = pattern
        .strip_prefix('^')
        .and_then(|p| p.strip_suffix('$'))
        .unwrap_or_else(|| panic!("patterns must be anchored: {pattern}"));
    let chars: Vec<char> = p.chars().collect();
    let mut atoms: Vec<Atom> = vec![];
    let mut i = 0;
    while i < chars.len() {
        let mut set = vec![];
        if chars[i] == '[' {
            i += 1;
            while chars[i] != ']' {
                let c = chars[i];
                if i + 2 < chars.len() && chars[i + 1] == '-' && chars[i + 2] != ']' {
                    set.push((c, chars[i + 2]));
                    i += 3;
                } else {
                    set.push((c, c));
                    i += 1;
                }
            }
            i += 1;
        } else {
            set.push((chars[i], chars[i]));
            i += 1;
        }
        let (mut lo, mut hi) = (1, 1);
        if i < chars.len() {
            match chars[i] {
                '*' => (lo, hi, i) = (0, usize::MAX, i + 1),
                '+' => (lo, hi, i) = (1, usize::MAX, i + 1),
                '?' => (lo, hi, i) = (0, 1, i + 1),
                '{' => {
                    let end = i + chars[i..].iter().position(|c| *c == '}').expect("}");
                    let inner: String = chars[i + 1..end].iter().collect();
                    let (a, b) = inner.split_once(',').unwrap_or((&inner, &inner));
                    lo = a.trim().parse().expect("quantifier");
                    hi = if b.trim().is_empty() {
                        usize::MAX
                    } else {
                        b.trim().parse().expect("quantifier")
                    };
                    i = end + 1;
                }
                _ => {}
            }
        }
        atoms.push((set, lo, hi));
    }
    fn matches(atoms: &[Atom], text: &[char]) -> bool {
        let Some(((set, lo, hi), rest)) = atoms.split_first() else {
            return text.is_empty();
        };
        let in_set = |c: char| set.iter().any(|(a, b)| *a <= c && c <= *b);
        let run = text.iter().take_while(|c| in_set(**c)).count();
        (*lo..=(*hi).min(run))
            .rev()
            .any(|k| matches(rest, &text[k..]))
    }
    let text: Vec<char> = text.chars().collect();
    matches(&atoms, &text)
}

fn is_date_time(s: &str) -> bool {
    let b = s.as_bytes();
    let digits =
        |r: std::ops::Range<usize>| r.clone().all(|i| b.get(i).is_some_and(u8::is_ascii_digit));
    b.len() >= 20
        && digits(0..4)
        && b[4] == b'-'
        && digits(5..7)
        && b[7] == b'-'
        && digits(8..10)
        && (b[10] == b'T' || b[10] == b't')
        && digits(11..13)
        && b[13] == b':'
        && digits(14..16)
        && b[16] == b':'
        && digits(17..19)
        && (s.ends_with('Z') || s.ends_with('z') || s[19..].contains('+') || s[19..].contains('-'))
}

// ---------------------------------------------------------------------------------------------
// Document helpers

/// An operation object.
fn operation<'a>(doc: &'a Value, method: &str, path: &str) -> &'a Value {
    let op = &doc["paths"][path][method.to_lowercase()];
    assert!(op.is_object(), "{method} {path} is not documented");
    op
}

/// The response object of `status` for an operation, `$ref`s resolved.
fn response<'a>(doc: &'a Value, method: &str, path: &str, status: u16) -> &'a Value {
    let op = operation(doc, method, path);
    let r = op["responses"]
        .get(status.to_string())
        .unwrap_or_else(|| panic!("{method} {path} does not document status {status}"));
    match r.get("$ref").and_then(Value::as_str) {
        Some(reference) => resolve(doc, reference),
        None => r,
    }
}

/// The request examples of an operation, by name.
fn request_examples(doc: &Value, method: &str, path: &str) -> Vec<(String, Value)> {
    let content = &operation(doc, method, path)["requestBody"]["content"]["application/json"];
    let mut out = vec![];
    if let Some(e) = content.get("example") {
        out.push(("example".to_string(), e.clone()));
    }
    if let Some(es) = content.get("examples").and_then(Value::as_object) {
        for (name, e) in es {
            out.push((name.clone(), e["value"].clone()));
        }
    }
    out
}

/// Asserts that a real reply is documented for the operation and matches its schema.
#[track_caller]
fn assert_documented(doc: &Value, method: &str, path: &str, reply: &Reply) {
    let r = response(doc, method, path, reply.status);
    match r["content"].as_object() {
        None => assert!(
            reply.body.is_empty(),
            "{method} {path} {}: undocumented body {}",
            reply.status,
            reply.body
        ),
        Some(content) => {
            if let Some(media) = content.get("application/json") {
                let schema = &media["schema"];
                let errors = check(doc, schema, &reply.json(), "$");
                assert!(
                    errors.is_empty(),
                    "{method} {path} {} does not match its schema:\n{}\nbody: {}",
                    reply.status,
                    errors.join("\n"),
                    reply.body
                );
            } else {
                assert!(
                    content.contains_key("text/plain"),
                    "undocumented media types"
                );
            }
        }
    }
}

/// The error codes listed in the description of `Error.error.code`.
fn documented_error_codes(doc: &Value) -> BTreeSet<String> {
    let description = doc["components"]["schemas"]["Error"]["properties"]["error"]["properties"]
        ["code"]["description"]
        .as_str()
        .expect("Error code description");
    let list = description.split_once(':').map_or("", |(_, l)| l);
    list.split(|c: char| c == ',' || c == '.' || c.is_whitespace())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The tests

#[test]
fn document_is_openapi_3_1_with_a_bearer_scheme() {
    let doc = openapi();
    assert!(doc["openapi"]
        .as_str()
        .is_some_and(|v| v.starts_with("3.1")));
    assert_eq!(
        doc["components"]["securitySchemes"]["bearerAuth"]["scheme"],
        json!("bearer")
    );
    // the name parameter carries the naming rule
    let p = &doc["components"]["parameters"]["EnvironmentName"];
    assert_eq!(p["schema"]["pattern"], json!("^[A-Za-z0-9_.-]{1,64}$"));
    let pattern = "^[A-Za-z0-9_.-]{1,64}$";
    assert!(pattern_matches(pattern, "arm-7.b_c"));
    assert!(pattern_matches(pattern, &"a".repeat(64)));
    assert!(!pattern_matches(pattern, &"a".repeat(65)));
    assert!(!pattern_matches(pattern, ""));
    assert!(!pattern_matches(pattern, "a b"));
    assert!(pattern_matches("^[a-z][a-z0-9_]*$", "not_found2"));
    assert!(!pattern_matches("^[a-z][a-z0-9_]*$", "NotFound"));
    // operations outside /v1 and the page's data routes need no token, those under /v1
    // and /ui/api inherit the bearer scheme
    for (method, path) in documented_routes(&doc) {
        let op = operation(&doc, &method, &path);
        if path.starts_with("/v1/") || path.starts_with("/ui/api/") {
            assert!(
                op.get("security").is_none(),
                "{method} {path} overrides security"
            );
            assert!(
                op["responses"].get("401").is_some(),
                "{method} {path} does not document 401"
            );
        } else {
            assert_eq!(
                op["security"],
                json!([]),
                "{method} {path} should need no token"
            );
        }
        // every error status answers the Error schema
        for (status, r) in op["responses"].as_object().expect("responses") {
            if status.starts_with('4') || status.starts_with('5') {
                let r = match r.get("$ref").and_then(Value::as_str) {
                    Some(reference) => resolve(&doc, reference),
                    None => r,
                };
                assert_eq!(
                    r["content"]["application/json"]["schema"]["$ref"],
                    json!("#/components/schemas/Error"),
                    "{method} {path} {status} is not the Error schema"
                );
            }
        }
    }
    // each write operation documents the contract's status classes
    for (method, path, statuses) in [
        (
            "PUT",
            "/v1/environments/{name}",
            &[200, 201, 400, 401, 413, 415, 422, 502, 504][..],
        ),
        (
            "POST",
            "/v1/environments/{name}/query",
            &[200, 400, 401, 404, 413, 415, 422, 502, 503, 504],
        ),
        (
            "POST",
            "/v1/environments/{name}/samples",
            &[200, 400, 401, 404, 413, 415, 422],
        ),
        ("DELETE", "/v1/environments/{name}", &[204, 401, 404]),
        ("GET", "/v1/environments", &[200, 401]),
    ] {
        for s in statuses {
            response(&doc, method, path, *s);
        }
    }
}

#[test]
fn documented_paths_equal_the_server_routes() {
    let doc = openapi();
    assert_eq!(
        documented_routes(&doc),
        server_routes(),
        "proto/openapi.yaml and clearance::server::ROUTES differ"
    );
}

#[test]
fn documented_examples_match_their_schemas() {
    let doc = openapi();
    let mut count = 0;
    for (method, path) in documented_routes(&doc) {
        let op = operation(&doc, &method, &path);
        if op.get("requestBody").is_some() {
            let schema = &op["requestBody"]["content"]["application/json"]["schema"];
            for (name, example) in request_examples(&doc, &method, &path) {
                let errors = check(&doc, schema, &example, "$");
                assert!(
                    errors.is_empty(),
                    "{method} {path} example {name}: {errors:?}"
                );
                count += 1;
            }
        }
        for (status, r) in op["responses"].as_object().expect("responses") {
            let r = match r.get("$ref").and_then(Value::as_str) {
                Some(reference) => resolve(&doc, reference),
                None => r,
            };
            if let Some(media) = r["content"].get("application/json") {
                if let Some(example) = media.get("example") {
                    let errors = check(&doc, &media["schema"], example, "$");
                    assert!(
                        errors.is_empty(),
                        "{method} {path} {status} example: {errors:?}"
                    );
                    count += 1;
                }
            }
        }
    }
    assert!(count >= 15, "only {count} examples checked");
    // the paper example is examples/paper_environment.json
    let paper = request_examples(&doc, "PUT", "/v1/environments/{name}")
        .into_iter()
        .find(|(n, _)| n == "paper")
        .expect("a paper example");
    assert_eq!(
        paper.1,
        paper_spec(),
        "openapi paper example != examples/paper_environment.json"
    );
    // the query answer example keeps lower_bound = distance - z * std
    let e = &operation(&doc, "POST", "/v1/environments/{name}/query")["responses"]["200"]
        ["content"]["application/json"]["example"];
    let (d, s, l) = (
        e["distance"][0].as_f64().expect("d"),
        e["std"][0].as_f64().expect("s"),
        e["lower_bound"][0].as_f64().expect("l"),
    );
    assert!((l - (d - z_for(0.95) * s)).abs() < 1e-6);
}

#[test]
fn the_checker_rejects_what_the_schemas_forbid() {
    // so that the checks above can fail
    let doc = openapi();
    let state_schema = json!({"$ref": "#/components/schemas/QueryAnswer"});
    let good = json!({"model_version": 1, "distance": [1.0], "std": [0.1],
                      "lower_bound": [0.8], "source": ["model"]});
    assert!(check(&doc, &state_schema, &good, "$").is_empty());
    let with_gradients = json!({"model_version": 1, "distance": [1.0], "std": [0.1],
        "lower_bound": [0.8], "source": ["model"], "gradient": [[0.1, 0.2]],
        "lower_bound_gradient": [[0.05, 0.1]]});
    assert!(check(&doc, &state_schema, &with_gradients, "$").is_empty());
    for bad in [
        json!({"model_version": 1, "distance": [1.0], "std": [0.1], "lower_bound": [0.8],
               "source": ["model"], "lower_bound_gradient": [["x"]]}),
        json!({"model_version": 1, "distance": [1.0], "std": [0.1], "lower_bound": [0.8]}),
        json!({"model_version": 1, "distance": [1.0], "std": [0.1], "lower_bound": [0.8],
               "source": ["guess"]}),
        json!({"model_version": 0, "distance": [1.0], "std": [0.1], "lower_bound": [0.8],
               "source": ["model"]}),
        json!({"model_version": 1, "distance": ["1"], "std": [0.1], "lower_bound": [0.8],
               "source": ["model"]}),
        json!({"model_version": 1, "distance": [1.0], "std": [-0.1], "lower_bound": [0.8],
               "source": ["model"]}),
        json!({"model_version": 1, "distance": [1.0], "std": [0.1], "lower_bound": [0.8],
               "source": ["model"], "extra": 1}),
    ] {
        assert!(
            !check(&doc, &state_schema, &bad, "$").is_empty(),
            "accepted {bad}"
        );
    }
    let oracle = json!({"$ref": "#/components/schemas/Oracle"});
    assert!(check(
        &doc,
        &oracle,
        &json!({"kind": "simulated", "noise_std": 0.1, "seed": 1}),
        "$"
    )
    .is_empty());
    assert!(!check(
        &doc,
        &oracle,
        &json!({"kind": "http", "noise_std": 0.1, "seed": 1}),
        "$"
    )
    .is_empty());
    let error = json!({"$ref": "#/components/schemas/Error"});
    assert!(!check(
        &doc,
        &error,
        &json!({"error": {"code": "Bad Code", "message": "m"}}),
        "$"
    )
    .is_empty());
    assert!(!check(&doc, &error, &json!({"message": "m"}), "$").is_empty());
}

#[test]
fn request_examples_are_accepted_by_the_server_and_answers_match_the_schemas() {
    let doc = openapi();
    let app = AppOptions::default()
        .arg("--oracle-allow", "127.0.0.1")
        .start();
    let env_path = "/v1/environments/{name}";
    let query_path = "/v1/environments/{name}/query";
    let samples_path = "/v1/environments/{name}/samples";
    // every PUT example creates (201) then replaces (200)
    let puts = request_examples(&doc, "PUT", env_path);
    assert!(puts.iter().any(|(n, _)| n == "contract"));
    for (name, spec) in &puts {
        let env = format!("ex-{name}");
        let r = app.put_env(&env, spec);
        assert_eq!(r.status, 201, "PUT example {name}: {}", r.body);
        assert_documented(&doc, "PUT", env_path, &r);
        assert_eq!(
            r.json()["spec"],
            *spec,
            "the state echoes the spec as given"
        );
        let mut light = spec.clone();
        light["training"] = json!({"samples": 0});
        let r = app.put_env(&env, &light);
        assert_eq!(r.status, 200, "replace with example {name}: {}", r.body);
        assert_documented(&doc, "PUT", env_path, &r);
        // unknown fields are refused where the schema says additionalProperties: false
        let mut extra = spec.clone();
        extra["unknown_field"] = json!(1);
        let r = app.put_env("ex-refused", &extra);
        assert_documented(&doc, "PUT", env_path, &r);
        assert!(r.status == 400 || r.status == 422, "{}", r.body);
    }
    // the 7-DOF query and samples examples go to the paper environment
    app.put_env(
        "ex-paper",
        &puts.iter().find(|(n, _)| n == "paper").expect("paper").1,
    )
    .expect(200);
    for (name, body) in request_examples(&doc, "POST", query_path) {
        let r = app.query("ex-paper", &body);
        assert_eq!(r.status, 200, "query example {name}: {}", r.body);
        assert_documented(&doc, "POST", query_path, &r);
        let n = body["configurations"].as_array().map_or(0, Vec::len);
        assert_eq!(floats(&r.json()["distance"]).len(), n);
        assert_eq!(
            r.json().get("gradient").is_some(),
            body["gradient"] == json!(true),
            "gradient present iff asked for"
        );
        assert_eq!(
            r.json().get("lower_bound_gradient").is_some(),
            body["gradient"] == json!(true),
            "lower_bound_gradient present iff gradients are asked for"
        );
        if let Some(g) = r.json().get("lower_bound_gradient") {
            assert_eq!(matrix(g).len(), n);
            assert!(matrix(g).iter().all(|row| row.len() == 7));
        }
        let mut extra = body.clone();
        extra["unknown_field"] = json!(1);
        let r = app.query("ex-paper", &extra);
        assert_documented(&doc, "POST", query_path, &r);
        assert!(r.status == 400 || r.status == 422);
    }
    for (name, body) in request_examples(&doc, "POST", samples_path) {
        let r = app.upload("ex-paper", &body);
        assert_eq!(r.status, 200, "samples example {name}: {}", r.body);
        assert_documented(&doc, "POST", samples_path, &r);
        let mut extra = body.clone();
        extra["unknown_field"] = json!(1);
        let r = app.upload("ex-paper", &extra);
        assert_documented(&doc, "POST", samples_path, &r);
        assert!(r.status == 400 || r.status == 422);
    }
    let suggest_path = "/v1/environments/{name}/suggest";
    let suggests = request_examples(&doc, "POST", suggest_path);
    assert!(!suggests.is_empty(), "suggest has an example");
    for (name, body) in suggests {
        let r = app
            .call("POST", "/v1/environments/ex-paper/suggest")
            .json(&body)
            .send();
        assert_eq!(r.status, 200, "suggest example {name}: {}", r.body);
        assert_documented(&doc, "POST", suggest_path, &r);
        let mut extra = body.clone();
        extra["unknown_field"] = json!(1);
        let r = app
            .call("POST", "/v1/environments/ex-paper/suggest")
            .json(&extra)
            .send();
        assert_documented(&doc, "POST", suggest_path, &r);
        assert!(r.status == 400 || r.status == 422);
    }
    let r = app.get("/v1/environments");
    assert_documented(&doc, "GET", "/v1/environments", &r);
    let r = app.get_env("ex-paper");
    assert_documented(&doc, "GET", env_path, &r);
    let r = app.delete_env("ex-contract");
    assert_eq!(r.status, 204);
    assert_documented(&doc, "DELETE", env_path, &r);
    for path in ["/healthz", "/readyz", "/metrics"] {
        let r = app.get(path);
        assert_documented(&doc, "GET", path, &r);
    }
}

#[test]
fn real_error_answers_match_the_documented_statuses_and_error_schema() {
    let doc = openapi();
    let app = AppOptions::default()
        .arg("--max-batch", 4)
        .arg("--body-limit", 8192)
        .start();
    app.create_env("e", &quick_spec(2, 10));
    let env_path = "/v1/environments/{name}";
    let query_path = "/v1/environments/{name}/query";
    let samples_path = "/v1/environments/{name}/samples";
    let cases: Vec<(&str, &str, Reply)> = vec![
        ("GET", env_path, app.get_env("missing")),
        ("DELETE", env_path, app.delete_env("missing")),
        ("PUT", env_path, app.put_env("bad$name", &quick_spec(2, 0))),
        ("PUT", env_path, app.call("PUT", "/v1/environments/x").raw_json("{").send()),
        (
            "PUT",
            env_path,
            app.put_env("x", &json!({"robot": {"links": []}, "oracle": {"kind": "simulated", "noise_std": 0.1, "seed": 1}})),
        ),
        (
            "PUT",
            env_path,
            app.call("PUT", "/v1/environments/x").raw(Some("text/plain"), b"{}").send(),
        ),
        ("POST", query_path, app.query("missing", &json!({"configurations": [[0.0, 0.0]]}))),
        ("POST", query_path, app.query("e", &json!({"configurations": [[0.0]]}))),
        ("POST", query_path, app.query("e", &json!({"configurations": [[0.0, 0.0]], "x": 1}))),
        ("POST", query_path, app.query("e", &json!({"configurations": vec![[0.0, 0.0]; 5]}))),
        (
            "POST",
            query_path,
            app.call("POST", "/v1/environments/e/query")
                .raw_json(&format!("{{\"configurations\": [[0.0, 0.0]], \"pad\": \"{}\"}}", "x".repeat(9000)))
                .send(),
        ),
        (
            "POST",
            samples_path,
            app.upload("e", &json!({"configurations": [[0.0, 0.0]], "distances": [1.0, 2.0]})),
        ),
        ("GET", "/v1/environments", app.call("POST", "/v1/environments").json(&json!({})).send()),
    ];
    let codes = documented_error_codes(&doc);
    for (method, path, reply) in &cases {
        let code = reply.expect_error(&[400, 404, 405, 413, 415, 422]);
        assert!(
            codes.contains(&code),
            "error code {code} is not documented: {codes:?}"
        );
        // the status is documented for the operation (405: for the path's operations)
        let op_method = if reply.status == 405 { "GET" } else { method };
        assert_documented(&doc, op_method, path, reply);
        assert!(!code.is_empty());
    }
    let statuses: BTreeSet<u16> = cases.iter().map(|(_, _, r)| r.status).collect();
    for s in [404, 405, 413, 415] {
        assert!(statuses.contains(&s), "no case produced {s}: {statuses:?}");
    }
    // v1.1: conditions on writes and pinned versions
    let upload = json!({"configurations": [[0.1, 0.2]], "distances": [1.5]});
    let keyed = |body: &Value| {
        app.call("POST", "/v1/environments/e/samples")
            .header("Idempotency-Key", "contract-1")
            .json(body)
            .send()
    };
    keyed(&upload).expect(200);
    let v11: Vec<(&str, &str, Reply, u16)> = vec![
        (
            "PUT",
            env_path,
            app.call("PUT", "/v1/environments/e")
                .header("If-Match", "\"stale-1\"")
                .json(&quick_spec(2, 10))
                .send(),
            412,
        ),
        (
            "DELETE",
            env_path,
            app.call("DELETE", "/v1/environments/e")
                .header("If-Match", "\"stale-1\"")
                .send(),
            412,
        ),
        (
            "POST",
            samples_path,
            keyed(&json!({"configurations": [[0.3, 0.2]], "distances": [1.5]})),
            422,
        ),
        (
            "POST",
            samples_path,
            app.call("POST", "/v1/environments/e/samples")
                .header("If-Match", "unquoted")
                .json(&upload)
                .send(),
            400,
        ),
        (
            "POST",
            query_path,
            app.query(
                "e",
                &json!({"configurations": [[0.0, 0.0]], "model_version": 99}),
            ),
            409,
        ),
    ];
    for (method, path, reply, status) in &v11 {
        let code = reply.expect_error(&[*status]);
        assert!(
            codes.contains(&code),
            "error code {code} is not documented: {codes:?}"
        );
        assert_documented(&doc, method, path, reply);
    }
    let token_app = AppOptions::default().token("t").start();
    let r = token_app.call("GET", "/v1/environments").no_token().send();
    let code = r.expect_error(&[401]);
    assert!(codes.contains(&code), "error code {code} is not documented");
    assert_documented(&doc, "GET", "/v1/environments", &r);
}

/// The header names an operation documents for `status`.
fn documented_headers(doc: &Value, method: &str, path: &str, status: u16) -> BTreeSet<String> {
    response(doc, method, path, status)["headers"]
        .as_object()
        .map(|h| h.keys().map(|k| k.to_ascii_lowercase()).collect())
        .unwrap_or_default()
}

#[test]
fn the_headers_of_retries_concurrency_and_async_training_are_documented_and_sent() {
    let doc = openapi();
    let app = TestApp::start();
    let env_path = "/v1/environments/{name}";
    let samples_path = "/v1/environments/{name}/samples";
    // the request headers of v1.1 are documented parameters of the writes
    for (method, path, names) in [
        (
            "PUT",
            env_path,
            &["Idempotency-Key", "If-Match", "If-None-Match", "Prefer"][..],
        ),
        ("POST", samples_path, &["Idempotency-Key", "If-Match"][..]),
        ("DELETE", env_path, &["Idempotency-Key", "If-Match"][..]),
    ] {
        let params: Vec<Value> = operation(&doc, method, path)["parameters"]
            .as_array()
            .cloned()
            .unwrap_or_default()
            .iter()
            .map(|p| match p.get("$ref").and_then(Value::as_str) {
                Some(r) => resolve(&doc, r).clone(),
                None => p.clone(),
            })
            .collect();
        for name in names {
            assert!(
                params
                    .iter()
                    .any(|p| p["name"] == *name && p["in"] == "header"),
                "{method} {path} does not document the header {name}"
            );
        }
    }
    // and what the answers send is documented
    let created = app
        .call("PUT", "/v1/environments/e")
        .header("Idempotency-Key", "h-1")
        .json(&quick_spec(2, 10))
        .send();
    created.expect(201);
    assert!(created.header("etag").is_some());
    assert!(documented_headers(&doc, "PUT", env_path, 201).contains("etag"));
    assert_documented(&doc, "PUT", env_path, &created);
    let replayed = app
        .call("PUT", "/v1/environments/e")
        .header("Idempotency-Key", "h-1")
        .json(&quick_spec(2, 10))
        .send();
    assert_eq!(replayed.header("idempotent-replayed"), Some("true"));
    assert!(documented_headers(&doc, "PUT", env_path, 201).contains("idempotent-replayed"));
    let got = app.get_env("e");
    assert!(got.header("etag").is_some());
    assert!(documented_headers(&doc, "GET", env_path, 200).contains("etag"));
    let uploaded = app.upload(
        "e",
        &json!({"configurations": [[0.1, 0.2]], "distances": [1.5]}),
    );
    assert!(uploaded.header("etag").is_some());
    assert!(documented_headers(&doc, "POST", samples_path, 200).contains("etag"));
    let accepted = app
        .call("PUT", "/v1/environments/later")
        .header("Prefer", "respond-async")
        .json(&quick_spec(2, 10))
        .send();
    accepted.expect(202);
    let documented = documented_headers(&doc, "PUT", env_path, 202);
    for name in ["location", "preference-applied"] {
        assert!(accepted.header(name).is_some(), "no {name} on the 202");
        assert!(
            documented.contains(name),
            "{name} of the 202 is not documented"
        );
    }
    assert_documented(&doc, "PUT", env_path, &accepted);
    // the training's state, while it lasts, and the state after it, match the GET schema
    assert_documented(&doc, "GET", env_path, &app.get_env("later"));
}
