//! A remote distance sensor over HTTP: the service's `{"kind": "http"}` oracle, and the
//! operator's allowlist of the sensors an environment may name.
//!
//! A sensor URL is a request the service makes on a client's behalf, so it is treated as
//! untrusted: only hosts the operator lists with `--oracle-allow` are reached, redirects are
//! not followed, URLs with credentials are refused, and errors say that the sensor did not
//! answer without the transport's detail (which would tell a closed port from a live one).

use clearance_core::oracle::Oracle;
use clearance_core::OracleError;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;
use ureq::http::Uri;

/// The remote sensors environments may use: `host` or `host:port` entries (a host without a
/// port allows every port), or `*` for any host. Empty (the default) allows none.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct OracleAllowlist {
    any: bool,
    entries: Vec<(String, Option<u16>)>,
}

impl OracleAllowlist {
    /// Allows every host (`--oracle-allow '*'`).
    pub fn any() -> Self {
        Self {
            any: true,
            entries: Vec::new(),
        }
    }

    /// Whether no host at all is allowed.
    pub fn is_empty(&self) -> bool {
        !self.any && self.entries.is_empty()
    }

    /// Checks a sensor URL: http or https, no credentials, a host on the list. The error
    /// message never repeats the URL's credentials.
    pub fn check(&self, url: &str) -> Result<(), String> {
        let uri: Uri = url
            .parse()
            .map_err(|_| "oracle.url is not a valid http(s) URL".to_string())?;
        let default_port = match uri.scheme_str() {
            Some("http") => 80,
            Some("https") => 443,
            _ => return Err("oracle.url must start with http:// or https://".into()),
        };
        let authority = uri
            .authority()
            .ok_or_else(|| "oracle.url has no host".to_string())?;
        if authority.as_str().contains('@') {
            return Err("oracle.url must not carry credentials".into());
        }
        let host = normalise_host(authority.host());
        let port = authority.port_u16().unwrap_or(default_port);
        let listed = self
            .entries
            .iter()
            .any(|(h, p)| *h == host && p.is_none_or(|p| p == port));
        if self.any || listed {
            Ok(())
        } else {
            Err(format!(
                "oracle.url host {host}:{port} is not allowed by this server \
                 (the operator lists sensors with --oracle-allow)"
            ))
        }
    }
}

fn normalise_host(host: &str) -> String {
    host.trim_start_matches('[')
        .trim_end_matches(']')
        .to_ascii_lowercase()
}

impl FromStr for OracleAllowlist {
    type Err = String;

    /// Comma-separated entries: `*`, `host` or `host:port` (IPv6 in brackets: `[::1]:8000`).
    fn from_str(text: &str) -> Result<Self, String> {
        let mut list = Self::default();
        for entry in text.split(',').map(str::trim).filter(|e| !e.is_empty()) {
            if entry == "*" {
                list.any = true;
                continue;
            }
            let uri: Uri = format!("http://{entry}/").parse().map_err(|_| {
                format!("bad --oracle-allow entry {entry:?}: use host or host:port")
            })?;
            let authority = uri
                .authority()
                .filter(|a| !a.as_str().contains('@') && !a.host().is_empty())
                .ok_or_else(|| {
                    format!("bad --oracle-allow entry {entry:?}: use host or host:port")
                })?;
            list.entries
                .push((normalise_host(authority.host()), authority.port_u16()));
        }
        Ok(list)
    }
}

/// A remote sensor: POSTs `{"configurations": [[...], ...]}` to `url` and expects
/// `{"distances": [...]}`, one per configuration, within `timeout`.
///
/// Averaging `repeats` readings is done by asking for each configuration `repeats` times in
/// the same request.
///
/// The allowlist is checked again before every call, so a stored environment whose host the
/// operator has since removed gets oracle errors rather than traffic.
#[derive(Debug, Clone)]
pub struct RemoteOracle {
    url: String,
    agent: ureq::Agent,
    noise_std: Option<f64>,
    allow: Arc<OracleAllowlist>,
}

impl RemoteOracle {
    /// A sensor at `url` (http or https) answering within `timeout`, reachable only while
    /// `allow` permits it.
    pub fn new(
        url: impl Into<String>,
        timeout: Duration,
        noise_std: Option<f64>,
        allow: Arc<OracleAllowlist>,
    ) -> Self {
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            .http_status_as_error(false)
            .max_redirects(0)
            .build()
            .new_agent();
        Self {
            url: url.into(),
            agent,
            noise_std,
            allow,
        }
    }

    /// Where the sensor listens.
    pub fn url(&self) -> &str {
        &self.url
    }
}

/// What a transport failure says: the same whether the port was closed, filtered or timed out.
const NO_ANSWER: &str = "the sensor did not answer";

#[derive(serde::Serialize)]
struct SensorRequest<'a> {
    configurations: Vec<&'a [f64]>,
}

#[derive(serde::Deserialize)]
struct SensorResponse {
    distances: Vec<f64>,
}

impl Oracle for RemoteOracle {
    fn read(&self, configurations: &[Vec<f64>], repeats: usize) -> Result<Vec<f64>, OracleError> {
        self.allow
            .check(&self.url)
            .map_err(OracleError::Unavailable)?;
        let repeats = repeats.max(1);
        let request = SensorRequest {
            configurations: configurations
                .iter()
                .flat_map(|q| std::iter::repeat_n(q.as_slice(), repeats))
                .collect(),
        };
        let mut response = self
            .agent
            .post(&self.url)
            .send_json(&request)
            .map_err(|e| match e {
                ureq::Error::Timeout(_) => OracleError::Timeout(NO_ANSWER.into()),
                _ => OracleError::Unavailable(NO_ANSWER.into()),
            })?;
        let status = response.status();
        if !status.is_success() {
            return Err(OracleError::Unavailable(format!(
                "the sensor answered HTTP {}",
                status.as_u16()
            )));
        }
        let body: SensorResponse = response.body_mut().read_json().map_err(|e| match e {
            ureq::Error::Timeout(_) => OracleError::Timeout(NO_ANSWER.into()),
            _ => OracleError::BadResponse("the sensor's answer is not the expected JSON".into()),
        })?;
        let expected = configurations.len() * repeats;
        if body.distances.len() != expected {
            return Err(OracleError::BadResponse(format!(
                "expected {expected} distances, got {}",
                body.distances.len()
            )));
        }
        if body.distances.iter().any(|d| !d.is_finite()) {
            return Err(OracleError::BadResponse(
                "a distance is not a finite number".into(),
            ));
        }
        Ok(body
            .distances
            .chunks(repeats)
            .map(|c| c.iter().sum::<f64>() / repeats as f64)
            .collect())
    }

    fn noise_std(&self) -> Option<f64> {
        self.noise_std
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allow(text: &str) -> Arc<OracleAllowlist> {
        Arc::new(text.parse().unwrap())
    }

    #[test]
    fn remote_oracle_reports_unreachable_sensor() {
        let o = RemoteOracle::new(
            "http://127.0.0.1:9/",
            Duration::from_millis(200),
            None,
            allow("127.0.0.1"),
        );
        let e = o.read(&[vec![0.0]], 1).unwrap_err();
        assert!(matches!(
            e,
            OracleError::Unavailable(_) | OracleError::Timeout(_)
        ));
        assert!(!e.to_string().contains("127.0.0.1"), "{e}");
        assert!(matches!(
            o.exact(&[vec![0.0]]),
            Err(OracleError::Unsupported(_))
        ));
    }

    #[test]
    fn the_allowlist_admits_only_listed_hosts() {
        let list = allow("sensor.local:8000, 127.0.0.1, [::1]:9000");
        assert!(list.check("http://sensor.local:8000/d").is_ok());
        assert!(list.check("http://SENSOR.local:8000/d").is_ok());
        assert!(list.check("http://sensor.local:8001/d").is_err());
        assert!(list.check("https://127.0.0.1:1234/").is_ok());
        assert!(list.check("http://[::1]:9000/").is_ok());
        assert!(list.check("http://[::1]:9001/").is_err());
        assert!(list.check("http://localhost:8000/").is_err());
        assert!(list.check("ftp://127.0.0.1/").is_err());
        let e = list.check("http://user:secret@127.0.0.1/").unwrap_err();
        assert!(!e.contains("secret"), "{e}");
        assert!(OracleAllowlist::default()
            .check("http://127.0.0.1/")
            .is_err());
        assert!(OracleAllowlist::any().check("http://example.org/").is_ok());
        assert!("a b".parse::<OracleAllowlist>().is_err());
    }

    #[test]
    fn a_removed_host_gets_no_traffic() {
        let o = RemoteOracle::new(
            "http://127.0.0.1:9/",
            Duration::from_millis(200),
            None,
            allow("10.0.0.1"),
        );
        let e = o.read(&[vec![0.0]], 1).unwrap_err();
        assert!(e.to_string().contains("not allowed"), "{e}");
    }
}
