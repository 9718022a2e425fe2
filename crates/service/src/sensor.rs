//! A remote distance sensor over HTTP: the service's `{"kind": "http"}` oracle.

use clearance_core::oracle::Oracle;
use clearance_core::OracleError;
use std::time::Duration;

/// A remote sensor: POSTs `{"configurations": [[...], ...]}` to `url` and expects
/// `{"distances": [...]}`, one per configuration, within `timeout`.
///
/// Averaging `repeats` readings is done by asking for each configuration `repeats` times in
/// the same request.
#[derive(Debug, Clone)]
pub struct RemoteOracle {
    url: String,
    agent: ureq::Agent,
    noise_std: Option<f64>,
}

impl RemoteOracle {
    /// A sensor at `url` (http or https) answering within `timeout`.
    pub fn new(url: impl Into<String>, timeout: Duration, noise_std: Option<f64>) -> Self {
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            .http_status_as_error(false)
            .build()
            .new_agent();
        Self {
            url: url.into(),
            agent,
            noise_std,
        }
    }

    /// Where the sensor listens.
    pub fn url(&self) -> &str {
        &self.url
    }
}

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
                ureq::Error::Timeout(_) => OracleError::Timeout(format!("{}: {e}", self.url)),
                e => OracleError::Unavailable(format!("{}: {e}", self.url)),
            })?;
        let status = response.status();
        if !status.is_success() {
            return Err(OracleError::Unavailable(format!(
                "{} answered HTTP {}",
                self.url,
                status.as_u16()
            )));
        }
        let body: SensorResponse = response.body_mut().read_json().map_err(|e| match e {
            ureq::Error::Timeout(_) => OracleError::Timeout(format!("{}: {e}", self.url)),
            e => OracleError::BadResponse(format!("{}: {e}", self.url)),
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

    #[test]
    fn remote_oracle_reports_unreachable_sensor() {
        let o = RemoteOracle::new("http://127.0.0.1:9/", Duration::from_millis(200), None);
        let e = o.read(&[vec![0.0]], 1).unwrap_err();
        assert!(matches!(
            e,
            OracleError::Unavailable(_) | OracleError::Timeout(_)
        ));
        assert!(matches!(
            o.exact(&[vec![0.0]]),
            Err(OracleError::Unsupported(_))
        ));
    }
}
