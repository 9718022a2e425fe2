//! A strict parser of the Prometheus text exposition format (version 0.0.4), written against
//! the format's specification, for the metrics tests: it refuses what a Prometheus server
//! would refuse, and also what this project promises beyond the format (every family has
//! `# HELP` and `# TYPE`).
//!
//! Checked: line syntax (`# HELP name text`, `# TYPE name type`, other comments, samples
//! `name{label="value",...} value [timestamp]`); metric and label name syntax; label value and
//! HELP escapes (`\\`, `\"`, `\n` only); numbers (Go float syntax, `NaN`, `+Inf`, `-Inf`); at
//! most one HELP and one TYPE per family, the TYPE before its first sample; every family's
//! lines in one group; no series twice; sample names of a histogram (`_bucket` with `le`,
//! `_sum`, `_count`) and summary (`quantile`, `_sum`, `_count`); histogram buckets cumulative
//! with a `+Inf` bucket equal to `_count`; counters not negative.

use std::collections::{BTreeMap, BTreeSet};

/// One sample line.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The sample's own name (`x_bucket` for a histogram bucket).
    pub name: String,
    /// Labels in the order given.
    pub labels: Vec<(String, String)>,
    /// The value.
    pub value: f64,
}

impl Sample {
    /// A label's value.
    pub fn label(&self, key: &str) -> Option<&str> {
        self.labels
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// The series key: name and sorted labels.
    pub fn series(&self) -> String {
        let mut labels = self.labels.clone();
        labels.sort();
        let labels: Vec<String> = labels.iter().map(|(k, v)| format!("{k}={v:?}")).collect();
        format!("{}{{{}}}", self.name, labels.join(","))
    }
}

/// A metric family: name, type, help and its samples.
#[derive(Debug, Clone, Default)]
pub struct Family {
    /// `counter`, `gauge`, `histogram`, `summary` or `untyped`.
    pub kind: String,
    /// The HELP text (unescaped).
    pub help: Option<String>,
    /// Samples in order.
    pub samples: Vec<Sample>,
}

/// A parsed page.
#[derive(Debug, Clone, Default)]
pub struct Exposition {
    /// Families by name.
    pub families: BTreeMap<String, Family>,
}

impl Exposition {
    /// Every sample of every family.
    pub fn samples(&self) -> impl Iterator<Item = &Sample> {
        self.families.values().flat_map(|f| f.samples.iter())
    }

    /// Every series key (sample name and labels).
    pub fn series(&self) -> BTreeSet<String> {
        self.samples().map(Sample::series).collect()
    }

    /// The value of the sample `name` whose labels include all of `labels`; the sum when
    /// several match, `None` when none does.
    pub fn value(&self, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
        let matching: Vec<f64> = self
            .samples()
            .filter(|s| s.name == name)
            .filter(|s| labels.iter().all(|(k, v)| s.label(k) == Some(v)))
            .map(|s| s.value)
            .collect();
        (!matching.is_empty()).then(|| matching.iter().sum())
    }

    /// Every sample name (the names a PromQL query can use).
    pub fn sample_names(&self) -> BTreeSet<String> {
        self.samples().map(|s| s.name.clone()).collect()
    }
}

fn is_metric_name(s: &str) -> bool {
    let mut chars = s.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_' || c == ':')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':')
}

fn is_label_name(s: &str) -> bool {
    let mut chars = s.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        && !s.starts_with("__")
}

/// A float as Go's `strconv.ParseFloat` (what Prometheus uses) takes it, less hex floats.
fn parse_value(s: &str) -> Result<f64, String> {
    match s {
        "NaN" => return Ok(f64::NAN),
        "+Inf" | "Inf" => return Ok(f64::INFINITY),
        "-Inf" => return Ok(f64::NEG_INFINITY),
        _ => {}
    }
    let body = s.strip_prefix(['+', '-']).unwrap_or(s);
    let ok = !body.is_empty()
        && body
            .chars()
            .all(|c| c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '+' | '-'))
        && body
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_digit() || c == '.');
    if !ok {
        return Err(format!("bad number {s:?}"));
    }
    s.parse::<f64>()
        .map_err(|e| format!("bad number {s:?}: {e}"))
}

fn unescape(s: &str, quotes: bool, what: &str) -> Result<String, String> {
    let mut out = String::new();
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match chars.next() {
            Some('\\') => out.push('\\'),
            Some('n') => out.push('\n'),
            Some('"') if quotes => out.push('"'),
            other => return Err(format!("bad escape \\{other:?} in {what}")),
        }
    }
    Ok(out)
}

/// Label pairs in page order.
type Labels = Vec<(String, String)>;

/// `{a="x",b="y"}` (the braces included) at the start of `s`: the labels and the rest.
fn parse_labels(s: &str) -> Result<(Labels, &str), String> {
    let mut rest = s.strip_prefix('{').ok_or("expected {")?;
    let mut labels: Labels = vec![];
    loop {
        rest = rest.trim_start_matches([' ', '\t']);
        if let Some(after) = rest.strip_prefix('}') {
            return Ok((labels, after));
        }
        let eq = rest.find('=').ok_or("label without =")?;
        let name = rest[..eq].trim();
        if !is_label_name(name) {
            return Err(format!("bad label name {name:?}"));
        }
        if labels.iter().any(|(k, _)| k == name) {
            return Err(format!("label {name} twice"));
        }
        rest = rest[eq + 1..].trim_start_matches([' ', '\t']);
        rest = rest.strip_prefix('"').ok_or("label value not quoted")?;
        let mut end = None;
        let mut escaped = false;
        for (i, c) in rest.char_indices() {
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => {
                    end = Some(i);
                    break;
                }
                (false, '\n') => return Err("newline in a label value".into()),
                _ => {}
            }
        }
        let end = end.ok_or("unterminated label value")?;
        let value = unescape(&rest[..end], true, "a label value")?;
        labels.push((name.to_string(), value));
        rest = rest[end + 1..].trim_start_matches([' ', '\t']);
        if let Some(after) = rest.strip_prefix(',') {
            rest = after;
        } else if !rest.starts_with('}') {
            return Err("expected , or } after a label".into());
        }
    }
}

/// The family a sample name belongs to, given the TYPEs seen so far.
fn family_of(name: &str, types: &BTreeMap<String, String>) -> String {
    for suffix in ["_bucket", "_sum", "_count"] {
        if let Some(base) = name.strip_suffix(suffix) {
            if let Some(kind) = types.get(base) {
                if kind == "histogram" || (kind == "summary" && suffix != "_bucket") {
                    return base.to_string();
                }
            }
        }
    }
    name.to_string()
}

/// Parses `text` strictly; the first error found, with its line number.
pub fn parse(text: &str) -> Result<Exposition, String> {
    let mut page = Exposition::default();
    let mut types: BTreeMap<String, String> = BTreeMap::new();
    let mut finished: BTreeSet<String> = BTreeSet::new();
    let mut current: Option<String> = None;
    let mut seen: BTreeSet<String> = BTreeSet::new();
    for (n, line) in text.split('\n').enumerate() {
        let at = |e: String| format!("line {}: {e}: {line:?}", n + 1);
        if line.trim().is_empty() {
            continue;
        }
        let mut switch_to = |family: &str, current: &mut Option<String>| -> Result<(), String> {
            if current.as_deref() != Some(family) {
                if finished.contains(family) {
                    return Err(format!("family {family} is not in one group"));
                }
                if let Some(previous) = current.take() {
                    finished.insert(previous);
                }
                *current = Some(family.to_string());
            }
            Ok(())
        };
        if let Some(comment) = line.strip_prefix('#') {
            let words: Vec<&str> = comment.trim_start().splitn(3, ' ').collect();
            match words.first().copied() {
                Some("HELP") => {
                    let name = words.get(1).copied().unwrap_or("");
                    if !is_metric_name(name) {
                        return Err(at(format!("bad metric name {name:?} in HELP")));
                    }
                    switch_to(name, &mut current).map_err(at)?;
                    let family = page.families.entry(name.to_string()).or_default();
                    if family.help.is_some() {
                        return Err(at(format!("second HELP for {name}")));
                    }
                    let help =
                        unescape(words.get(2).copied().unwrap_or(""), false, "HELP").map_err(at)?;
                    family.help = Some(help);
                }
                Some("TYPE") => {
                    let name = words.get(1).copied().unwrap_or("");
                    let kind = words.get(2).copied().unwrap_or("").trim();
                    if !is_metric_name(name) {
                        return Err(at(format!("bad metric name {name:?} in TYPE")));
                    }
                    if !["counter", "gauge", "histogram", "summary", "untyped"].contains(&kind) {
                        return Err(at(format!("bad type {kind:?}")));
                    }
                    switch_to(name, &mut current).map_err(at)?;
                    let family = page.families.entry(name.to_string()).or_default();
                    if !family.kind.is_empty() {
                        return Err(at(format!("second TYPE for {name}")));
                    }
                    if !family.samples.is_empty() {
                        return Err(at(format!("TYPE of {name} after its samples")));
                    }
                    family.kind = kind.to_string();
                    types.insert(name.to_string(), kind.to_string());
                }
                _ => {} // another comment
            }
            continue;
        }
        let name_end = line
            .find(['{', ' ', '\t'])
            .ok_or_else(|| at("a sample without a value".into()))?;
        let name = &line[..name_end];
        if !is_metric_name(name) {
            return Err(at(format!("bad metric name {name:?}")));
        }
        let rest = &line[name_end..];
        let (labels, rest) = if rest.starts_with('{') {
            parse_labels(rest).map_err(at)?
        } else {
            (vec![], rest)
        };
        if !rest.starts_with([' ', '\t']) {
            return Err(at("no blank before the value".into()));
        }
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let value = match fields.as_slice() {
            [v] => parse_value(v),
            [v, ts] => {
                ts.parse::<i64>()
                    .map_err(|_| at(format!("bad timestamp {ts:?}")))?;
                parse_value(v)
            }
            _ => Err("expected a value and an optional timestamp".to_string()),
        }
        .map_err(at)?;
        let family = family_of(name, &types);
        switch_to(&family, &mut current).map_err(at)?;
        let kind = types.get(&family).cloned().unwrap_or_default();
        match kind.as_str() {
            "histogram" => {
                let is_bucket = name.ends_with("_bucket");
                if is_bucket != labels.iter().any(|(k, _)| k == "le") {
                    return Err(at(
                        "a histogram bucket needs le, and only buckets have it".into()
                    ));
                }
                if name == family {
                    return Err(at(
                        "a histogram sample must be _bucket, _sum or _count".into()
                    ));
                }
            }
            "summary" if name == family && !labels.iter().any(|(k, _)| k == "quantile") => {
                return Err(at("a summary sample needs quantile".into()));
            }
            "counter" if value < 0.0 || value.is_nan() => {
                return Err(at("a counter below zero".into()));
            }
            _ => {}
        }
        let sample = Sample {
            name: name.to_string(),
            labels,
            value,
        };
        if !seen.insert(sample.series()) {
            return Err(at("the same series twice".into()));
        }
        page.families
            .entry(family)
            .or_default()
            .samples
            .push(sample);
    }
    for (name, family) in &page.families {
        if family.kind.is_empty() {
            return Err(format!("family {name} has no TYPE"));
        }
        if family.help.as_deref().is_none_or(|h| h.trim().is_empty()) {
            return Err(format!("family {name} has no HELP"));
        }
        if family.kind == "histogram" {
            check_histogram(name, family)?;
        }
    }
    Ok(page)
}

/// Buckets cumulative in `le` order, a `+Inf` bucket, and `_count` equal to it, per label set.
fn check_histogram(name: &str, family: &Family) -> Result<(), String> {
    // per label set: the (le, count) buckets, `_count`, whether `_sum` was seen
    type Group = (Vec<(f64, f64)>, Option<f64>, bool);
    let mut groups: BTreeMap<String, Group> = BTreeMap::new();
    for s in &family.samples {
        let mut key: Vec<(String, String)> = s
            .labels
            .iter()
            .filter(|(k, _)| k != "le")
            .cloned()
            .collect();
        key.sort();
        let group = groups.entry(format!("{key:?}")).or_default();
        if s.name.ends_with("_bucket") {
            let le = parse_value(s.label("le").unwrap_or(""))?;
            group.0.push((le, s.value));
        } else if s.name.ends_with("_count") {
            group.1 = Some(s.value);
        } else {
            group.2 = true;
        }
    }
    for (labels, (mut buckets, count, has_sum)) in groups {
        buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
        if buckets.last().map(|b| b.0) != Some(f64::INFINITY) {
            return Err(format!("{name}{labels}: no +Inf bucket"));
        }
        if buckets.windows(2).any(|w| w[1].1 < w[0].1) {
            return Err(format!("{name}{labels}: buckets not cumulative"));
        }
        if count != buckets.last().map(|b| b.1) {
            return Err(format!("{name}{labels}: _count is not the +Inf bucket"));
        }
        if !has_sum {
            return Err(format!("{name}{labels}: no _sum"));
        }
    }
    Ok(())
}

#[test]
fn the_parser_accepts_the_format_and_refuses_its_violations() {
    let good = "# HELP a_total Things.\n# TYPE a_total counter\na_total{x=\"1\",y=\"q\\\"\\\\\\n\"} 3\n\
                a_total{x=\"2\",} 4 1700000000000\n\n# a comment\n\
                # HELP h Time.\n# TYPE h histogram\nh_bucket{le=\"0.1\"} 1\nh_bucket{le=\"+Inf\"} 2\n\
                h_sum 0.3\nh_count 2\n# HELP g Level.\n# TYPE g gauge\ng NaN\ng{k=\"v\"} -Inf\n";
    let page = parse(good).unwrap();
    assert_eq!(page.families.len(), 3);
    assert_eq!(page.value("a_total", &[("x", "2")]), Some(4.0));
    assert_eq!(
        page.families["a_total"].samples[0].label("y"),
        Some("q\"\\\n")
    );
    let bad = [
        ("no HELP", "# TYPE a counter\na 1\n"),
        ("no TYPE", "# HELP a A.\na 1\n"),
        ("TYPE after samples", "# HELP a A.\na 1\n# TYPE a counter\n"),
        ("bad name", "# HELP 1a A.\n# TYPE 1a gauge\n1a 1\n"),
        ("bad label name", "# HELP a A.\n# TYPE a gauge\na{1x=\"v\"} 1\n"),
        ("reserved label", "# HELP a A.\n# TYPE a gauge\na{__x=\"v\"} 1\n"),
        ("bad escape", "# HELP a A.\n# TYPE a gauge\na{x=\"\\t\"} 1\n"),
        ("unquoted value", "# HELP a A.\n# TYPE a gauge\na{x=v} 1\n"),
        ("bad number", "# HELP a A.\n# TYPE a gauge\na 1,5\n"),
        ("no value", "# HELP a A.\n# TYPE a gauge\na\n"),
        ("twice", "# HELP a A.\n# TYPE a gauge\na 1\na 2\n"),
        ("negative counter", "# HELP a A.\n# TYPE a counter\na -1\n"),
        (
            "split family",
            "# HELP a A.\n# TYPE a gauge\na 1\n# HELP b B.\n# TYPE b gauge\nb 1\na{x=\"y\"} 1\n",
        ),
        (
            "not cumulative",
            "# HELP h H.\n# TYPE h histogram\nh_bucket{le=\"1\"} 2\nh_bucket{le=\"+Inf\"} 1\nh_sum 1\nh_count 1\n",
        ),
        (
            "no +Inf",
            "# HELP h H.\n# TYPE h histogram\nh_bucket{le=\"1\"} 2\nh_sum 1\nh_count 2\n",
        ),
        (
            "count differs",
            "# HELP h H.\n# TYPE h histogram\nh_bucket{le=\"+Inf\"} 2\nh_sum 1\nh_count 3\n",
        ),
        ("second TYPE", "# HELP a A.\n# TYPE a gauge\n# TYPE a gauge\na 1\n"),
        ("bad type", "# HELP a A.\n# TYPE a meter\na 1\n"),
    ];
    for (what, text) in bad {
        assert!(parse(text).is_err(), "accepted {what}: {text:?}");
    }
}
