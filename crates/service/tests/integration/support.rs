//! `TestApp`: the real `clearance serve` binary on an ephemeral 127.0.0.1 port with its own
//! data directory, driven over HTTP with a blocking `ureq` client; plus small environment
//! specs and numeric helpers shared by the test modules.
//!
//! A `TestApp` owns its child process (killed on drop) and, unless a directory was given, a
//! temporary data directory that outlives restarts of the server, so `stop` / `kill` followed
//! by `restart` reopens the same store.

#![allow(dead_code)]

use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long a server may take to print its address and to become ready.
const START_TIMEOUT: Duration = Duration::from_secs(60);
/// How long a SIGTERM'd server may take to exit.
const STOP_TIMEOUT: Duration = Duration::from_secs(30);

/// How to start a server.
#[derive(Debug, Clone, Default)]
pub struct AppOptions {
    /// Extra flags after `serve --listen 127.0.0.1:0 --data-dir DIR`.
    pub args: Vec<String>,
    /// `--api-token`; also sent by default on every request of the app's client.
    pub token: Option<String>,
    /// A data directory to use instead of a fresh temporary one.
    pub data_dir: Option<PathBuf>,
    /// Reuse connections (HTTP keep-alive) between requests of the app's client. Off by
    /// default: then an early rejection that closes its connection cannot disturb the next
    /// request; `errors::early_rejections_close_cleanly_or_keep_the_connection` turns it on
    /// to test exactly that.
    pub keep_alive: bool,
    /// Environment variables of the server process (`RUST_LOG`, ...).
    pub env: Vec<(String, String)>,
    /// A soft open-file limit for the server process (`ulimit -n` in a shell that then
    /// execs the server, so the child is still the server itself).
    pub fd_limit: Option<u32>,
}

impl AppOptions {
    /// Adds a flag and its value.
    pub fn arg(mut self, flag: &str, value: impl ToString) -> Self {
        self.args.push(flag.to_string());
        self.args.push(value.to_string());
        self
    }

    /// Sets the API token.
    pub fn token(mut self, token: &str) -> Self {
        self.token = Some(token.to_string());
        self
    }

    /// Sets an environment variable of the server process.
    pub fn env(mut self, key: &str, value: &str) -> Self {
        self.env.push((key.to_string(), value.to_string()));
        self
    }

    /// Starts the server under an open-file limit of `n`.
    pub fn fd_limit(mut self, n: u32) -> Self {
        self.fd_limit = Some(n);
        self
    }

    /// Reuses connections between requests.
    pub fn keep_alive(mut self) -> Self {
        self.keep_alive = true;
        self
    }

    /// Uses `dir` as the data directory.
    pub fn data_dir(mut self, dir: &Path) -> Self {
        self.data_dir = Some(dir.to_path_buf());
        self
    }

    /// Starts the server.
    pub fn start(self) -> TestApp {
        TestApp::start_with(self)
    }
}

/// A running `clearance serve`.
pub struct TestApp {
    child: Option<Child>,
    addr: SocketAddr,
    data_dir: PathBuf,
    _temp: Option<Arc<tempfile::TempDir>>,
    options: AppOptions,
    agent: ureq::Agent,
    stderr: Arc<Mutex<String>>,
}

/// An HTTP answer: status, headers (lower-case names) and body text.
#[derive(Debug, Clone)]
pub struct Reply {
    /// HTTP status code.
    pub status: u16,
    /// Response headers, names lower-cased.
    pub headers: Vec<(String, String)>,
    /// The body as text.
    pub body: String,
}

impl Reply {
    /// The body parsed as JSON; panics with the body when it is not JSON.
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {} body is not JSON ({e}): {:?}",
                self.status, self.body
            )
        })
    }

    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        let name = name.to_ascii_lowercase();
        self.headers
            .iter()
            .find(|(k, _)| *k == name)
            .map(|(_, v)| v.as_str())
    }

    /// Asserts the status, showing the body on failure; returns `self` for chaining.
    #[track_caller]
    pub fn expect(&self, status: u16) -> &Self {
        assert_eq!(
            self.status, status,
            "unexpected status, body: {}",
            self.body
        );
        self
    }

    /// Like [`Reply::expect_error`], returning the error's message.
    #[track_caller]
    pub fn expect_error_message(&self, statuses: &[u16]) -> String {
        self.expect_error(statuses);
        self.json()["error"]["message"]
            .as_str()
            .unwrap_or_default()
            .to_string()
    }

    /// Asserts a JSON error body `{"error": {"code": snake_case, "message": non-empty}}` and
    /// a status in `statuses`; returns the error code.
    #[track_caller]
    pub fn expect_error(&self, statuses: &[u16]) -> String {
        assert!(
            statuses.contains(&self.status),
            "status {} not in {statuses:?}, body: {}",
            self.status,
            self.body
        );
        let content_type = self.header("content-type").unwrap_or("");
        assert!(
            content_type.starts_with("application/json"),
            "error content-type {content_type:?} (status {}, body {})",
            self.status,
            self.body
        );
        let body = self.json();
        let error = body
            .get("error")
            .and_then(Value::as_object)
            .unwrap_or_else(|| panic!("no error object in {body}"));
        let code = error
            .get("code")
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no error.code string in {body}"));
        let message = error
            .get("message")
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no error.message string in {body}"));
        assert!(
            !code.is_empty()
                && code
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
            "error code {code:?} is not snake_case"
        );
        assert!(!message.trim().is_empty(), "empty error message in {body}");
        code.to_string()
    }
}

/// A request being built: method, path, optional body, headers.
pub struct Call<'a> {
    app: &'a TestApp,
    method: String,
    path: String,
    body: Option<Vec<u8>>,
    content_type: Option<String>,
    authorization: Option<String>,
    headers: Vec<(String, String)>,
    retry: bool,
}

impl Call<'_> {
    /// Does not retry an idempotent request whose pooled connection turned out closed.
    pub fn no_retry(mut self) -> Self {
        self.retry = false;
        self
    }

    /// A JSON body.
    pub fn json(mut self, value: &Value) -> Self {
        self.body = Some(value.to_string().into_bytes());
        self.content_type = Some("application/json".into());
        self
    }

    /// A raw body sent as `application/json`.
    pub fn raw_json(mut self, text: &str) -> Self {
        self.body = Some(text.as_bytes().to_vec());
        self.content_type = Some("application/json".into());
        self
    }

    /// A raw body with the given content type (`None`: no Content-Type header).
    pub fn raw(mut self, content_type: Option<&str>, body: &[u8]) -> Self {
        self.body = Some(body.to_vec());
        self.content_type = content_type.map(str::to_string);
        self
    }

    /// Sends `Authorization: Bearer TOKEN` instead of the app's token.
    pub fn bearer(mut self, token: &str) -> Self {
        self.authorization = Some(format!("Bearer {token}"));
        self
    }

    /// Sends this exact Authorization header value.
    pub fn authorization(mut self, value: &str) -> Self {
        self.authorization = Some(value.to_string());
        self
    }

    /// Sends no Authorization header.
    pub fn no_token(mut self) -> Self {
        self.authorization = Some(String::new());
        self
    }

    /// Adds a header.
    pub fn header(mut self, name: &str, value: &str) -> Self {
        self.headers.push((name.to_string(), value.to_string()));
        self
    }

    /// Sends the request; transport failures panic.
    ///
    /// An idempotent request (GET, PUT, DELETE) that fails in transport is sent once more on a
    /// fresh connection, as HTTP clients do when a pooled keep-alive connection was closed by
    /// the server (see `errors::early_rejections_close_cleanly_or_keep_the_connection` for the
    /// test of that behaviour itself).
    pub fn send(self) -> Reply {
        let idempotent = matches!(self.method.as_str(), "GET" | "PUT" | "DELETE" | "HEAD");
        let what = format!("{} {}{}", self.method, self.app.base_url(), self.path);
        let app = self.app;
        let again = (self.retry && idempotent).then(|| self.duplicate());
        let result = match (self.try_send(), again) {
            (Ok(r), _) => Ok(r),
            (Err(_), Some(again)) => again.try_send(),
            (Err(e), None) => Err(e),
        };
        result
            .unwrap_or_else(|e| panic!("{what} failed: {e}\nserver stderr:\n{}", app.stderr_tail()))
    }

    /// The request written by hand on a fresh connection (`Connection: close`), its answer read
    /// to the end: for methods an HTTP client library will not send.
    fn send_raw(self) -> std::io::Result<Reply> {
        use std::io::Write;
        let mut stream = std::net::TcpStream::connect(self.app.addr())?;
        stream.set_read_timeout(Some(Duration::from_secs(30)))?;
        let body = self.body.unwrap_or_default();
        let mut head = format!(
            "{} {} HTTP/1.1\r\nhost: {}\r\nconnection: close\r\ncontent-length: {}\r\n",
            self.method,
            self.path,
            self.app.addr(),
            body.len()
        );
        if let Some(ct) = &self.content_type {
            head.push_str(&format!("content-type: {ct}\r\n"));
        }
        let token = self
            .app
            .options
            .token
            .as_ref()
            .map(|t| format!("Bearer {t}"));
        if let Some(a) = self.authorization.or(token).filter(|a| !a.is_empty()) {
            head.push_str(&format!("authorization: {a}\r\n"));
        }
        for (k, v) in &self.headers {
            head.push_str(&format!("{k}: {v}\r\n"));
        }
        head.push_str("\r\n");
        stream.write_all(head.as_bytes())?;
        stream.write_all(&body)?;
        let mut raw = vec![];
        stream.read_to_end(&mut raw)?;
        let text = String::from_utf8_lossy(&raw);
        let bad = |m: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, m.to_string());
        let (head, body) = text
            .split_once("\r\n\r\n")
            .ok_or_else(|| bad("no header end"))?;
        let mut lines = head.lines();
        let status = lines
            .next()
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|c| c.parse().ok())
            .ok_or_else(|| bad("no status line"))?;
        let headers: Vec<(String, String)> = lines
            .filter_map(|l| l.split_once(':'))
            .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
            .collect();
        let chunked = headers
            .iter()
            .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"));
        let body = if chunked {
            dechunk(body).ok_or_else(|| bad("bad chunked body"))?
        } else {
            body.to_string()
        };
        Ok(Reply {
            status,
            headers,
            body,
        })
    }

    fn duplicate(&self) -> Self {
        Call {
            app: self.app,
            method: self.method.clone(),
            path: self.path.clone(),
            body: self.body.clone(),
            content_type: self.content_type.clone(),
            authorization: self.authorization.clone(),
            headers: self.headers.clone(),
            retry: false,
        }
    }

    /// Sends the request once; a transport failure is an error. A method outside the standard
    /// set (ureq sends only those) goes over a plain socket, as an HTTP/1.1 request of its own.
    pub fn try_send(self) -> Result<Reply, ureq::Error> {
        const STANDARD: [&str; 9] = [
            "GET", "POST", "PUT", "DELETE", "HEAD", "OPTIONS", "PATCH", "TRACE", "CONNECT",
        ];
        if !STANDARD.contains(&self.method.as_str()) {
            return self.send_raw().map_err(ureq::Error::Io);
        }
        let url = format!("{}{}", self.app.base_url(), self.path);
        let mut builder = ureq::http::Request::builder()
            .method(self.method.as_str())
            .uri(&url);
        if let Some(ct) = &self.content_type {
            builder = builder.header("content-type", ct);
        }
        let auth = match self.authorization {
            Some(a) if a.is_empty() => None,
            Some(a) => Some(a),
            None => self
                .app
                .options
                .token
                .as_ref()
                .map(|t| format!("Bearer {t}")),
        };
        if let Some(a) = auth {
            builder = builder.header("authorization", a);
        }
        for (k, v) in &self.headers {
            builder = builder.header(k, v);
        }
        let result = match self.body {
            Some(body) => self.app.agent.run(builder.body(body).expect("request")),
            None => self.app.agent.run(builder.body(()).expect("request")),
        };
        let mut response = result?;
        let status = response.status().as_u16();
        let headers = response
            .headers()
            .iter()
            .map(|(k, v)| {
                (
                    k.as_str().to_ascii_lowercase(),
                    v.to_str().unwrap_or("").to_string(),
                )
            })
            .collect();
        let body = response
            .body_mut()
            .with_config()
            .limit(256 * 1024 * 1024)
            .read_to_string()?;
        Ok(Reply {
            status,
            headers,
            body,
        })
    }
}

impl TestApp {
    /// A server with a fresh temporary data directory and default flags.
    pub fn start() -> TestApp {
        Self::start_with(AppOptions::default())
    }

    /// A server on the given data directory (kept after the app is dropped).
    pub fn start_in(dir: &Path) -> TestApp {
        Self::start_with(AppOptions::default().data_dir(dir))
    }

    /// A server with the given options.
    pub fn start_with(options: AppOptions) -> TestApp {
        let (data_dir, temp) = match &options.data_dir {
            Some(d) => (d.clone(), None),
            None => {
                let t = tempfile::Builder::new()
                    .prefix("clearance-it-")
                    .tempdir()
                    .expect("temporary data dir");
                (t.path().join("data"), Some(Arc::new(t)))
            }
        };
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(120)))
            .max_idle_connections(if options.keep_alive { 10 } else { 0 })
            .max_idle_connections_per_host(if options.keep_alive { 10 } else { 0 })
            .build()
            .new_agent();
        let mut app = TestApp {
            child: None,
            addr: "127.0.0.1:0".parse().expect("addr"),
            data_dir,
            _temp: temp,
            options,
            agent,
            stderr: Arc::new(Mutex::new(String::new())),
        };
        app.spawn();
        app
    }

    fn spawn(&mut self) {
        let binary = env!("CARGO_BIN_EXE_clearance");
        let mut command = match self.options.fd_limit {
            Some(n) => {
                let mut c = Command::new("sh");
                c.arg("-c")
                    .arg(format!("ulimit -n {n} && exec \"$0\" \"$@\""))
                    .arg(binary);
                c
            }
            None => Command::new(binary),
        };
        command.arg("serve");
        if !self.options.args.iter().any(|a| a == "--listen") {
            command.arg("--listen").arg("127.0.0.1:0");
        }
        command
            .arg("--data-dir")
            .arg(&self.data_dir)
            .args(&self.options.args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        for (key, _) in std::env::vars() {
            if key.starts_with("CLEARANCE_") || key == "RUST_LOG" {
                command.env_remove(key);
            }
        }
        for (key, value) in &self.options.env {
            command.env(key, value);
        }
        if let Some(t) = &self.options.token {
            command.arg("--api-token").arg(t);
        }
        let mut child = command.spawn().expect("spawning clearance serve");
        let stdout = child.stdout.take().expect("stdout");
        let stderr = child.stderr.take().expect("stderr");
        self.stderr = Arc::new(Mutex::new(String::new()));
        let sink = self.stderr.clone();
        std::thread::spawn(move || {
            let mut reader = BufReader::new(stderr);
            let mut buf = [0u8; 4096];
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                let mut s = sink.lock().unwrap_or_else(|p| p.into_inner());
                s.push_str(&String::from_utf8_lossy(&buf[..n]));
                if s.len() > 1 << 20 {
                    let cut = s.len() - (1 << 19);
                    let cut = (cut..s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(0);
                    s.drain(..cut);
                }
            }
        });
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout).lines();
            let first = lines.next();
            let _ = tx.send(first);
            // keep draining so the server never blocks on a full pipe
            for _ in lines {}
        });
        self.child = Some(child);
        let line = match rx.recv_timeout(START_TIMEOUT) {
            Ok(Some(Ok(line))) => line,
            other => panic!(
                "server printed no address line ({other:?}); stderr:\n{}",
                self.stderr_tail()
            ),
        };
        let addr = line
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("first stdout line {line:?} is not `listening on ADDR`"));
        self.addr = addr
            .trim()
            .parse()
            .unwrap_or_else(|e| panic!("bad address in {line:?}: {e}"));
        assert!(
            self.addr.ip().is_loopback() && self.addr.port() != 0,
            "server bound {addr}, expected 127.0.0.1 with a real port"
        );
        self.wait_ready();
    }

    fn wait_ready(&mut self) {
        let deadline = Instant::now() + START_TIMEOUT;
        loop {
            if let Some(child) = self.child.as_mut() {
                if let Ok(Some(status)) = child.try_wait() {
                    panic!(
                        "server exited with {status} before ready; stderr:\n{}",
                        self.stderr_tail()
                    );
                }
            }
            let url = format!("{}/readyz", self.base_url());
            if let Ok(r) = self.agent.get(&url).call() {
                if r.status().as_u16() == 200 {
                    return;
                }
            }
            assert!(
                Instant::now() < deadline,
                "server not ready within {START_TIMEOUT:?}; stderr:\n{}",
                self.stderr_tail()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// `http://127.0.0.1:PORT`.
    pub fn base_url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The data directory.
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// The options the server was started with.
    pub fn options(&self) -> &AppOptions {
        &self.options
    }

    /// The last part of what the server wrote to stderr.
    pub fn stderr_tail(&self) -> String {
        let s = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
        let start = s.len().saturating_sub(8000);
        let start = (start..=s.len())
            .find(|&i| s.is_char_boundary(i))
            .unwrap_or(0);
        s[start..].to_string()
    }

    /// A request to `path` (starting with `/`).
    pub fn call(&self, method: &str, path: &str) -> Call<'_> {
        Call {
            app: self,
            method: method.to_string(),
            path: path.to_string(),
            body: None,
            content_type: None,
            authorization: None,
            headers: vec![],
            retry: true,
        }
    }

    /// `GET path`.
    pub fn get(&self, path: &str) -> Reply {
        self.call("GET", path).send()
    }

    /// `PUT /v1/environments/{name}` with `spec`.
    pub fn put_env(&self, name: &str, spec: &Value) -> Reply {
        self.call("PUT", &format!("/v1/environments/{name}"))
            .json(spec)
            .send()
    }

    /// `PUT` that must succeed (200 or 201); returns the state.
    #[track_caller]
    pub fn create_env(&self, name: &str, spec: &Value) -> Value {
        let r = self.put_env(name, spec);
        assert!(
            r.status == 201 || r.status == 200,
            "PUT {name}: {} {}",
            r.status,
            r.body
        );
        r.json()
    }

    /// `GET /v1/environments/{name}`.
    pub fn get_env(&self, name: &str) -> Reply {
        self.get(&format!("/v1/environments/{name}"))
    }

    /// `DELETE /v1/environments/{name}`.
    pub fn delete_env(&self, name: &str) -> Reply {
        self.call("DELETE", &format!("/v1/environments/{name}"))
            .send()
    }

    /// `POST /v1/environments/{name}/query` with `body`.
    pub fn query(&self, name: &str, body: &Value) -> Reply {
        self.call("POST", &format!("/v1/environments/{name}/query"))
            .json(body)
            .send()
    }

    /// A query that must succeed; returns the answer.
    #[track_caller]
    pub fn query_ok(&self, name: &str, body: &Value) -> Value {
        let r = self.query(name, body);
        assert_eq!(r.status, 200, "query {name}: {}", r.body);
        r.json()
    }

    /// `POST /v1/environments/{name}/samples` with `body`.
    pub fn upload(&self, name: &str, body: &Value) -> Reply {
        self.call("POST", &format!("/v1/environments/{name}/samples"))
            .json(body)
            .send()
    }

    /// The Prometheus text of `/metrics`.
    pub fn metrics(&self) -> String {
        let r = self.call("GET", "/metrics").no_token().send();
        assert_eq!(r.status, 200, "metrics: {}", r.body);
        r.body
    }

    /// Graceful stop: SIGTERM, then wait for the exit (bounded); returns whether it exited 0.
    pub fn stop(&mut self) -> bool {
        let Some(mut child) = self.child.take() else {
            return true;
        };
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(child.id().to_string())
            .status();
        let deadline = Instant::now() + STOP_TIMEOUT;
        loop {
            match child.try_wait() {
                Ok(Some(status)) => return status.success(),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    panic!(
                        "server did not exit within {STOP_TIMEOUT:?} of SIGTERM; stderr:\n{}",
                        self.stderr_tail()
                    );
                }
            }
        }
    }

    /// Sends SIGTERM and returns at once (the server starts draining).
    pub fn terminate(&self) {
        if let Some(child) = &self.child {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(child.id().to_string())
                .status();
        }
    }

    /// Waits until what the server wrote to stderr satisfies `done` (bounded by `timeout`);
    /// returns the whole text so far, whether or not it did.
    pub fn wait_for_stderr(&self, timeout: Duration, done: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let text = self
                .stderr
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone();
            if done(&text) || Instant::now() >= deadline {
                return text;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Abrupt stop: SIGKILL, no chance to flush anything.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Starts the server again on the same data directory with the same options (stopping
    /// it first with SIGTERM if it still runs). The port changes.
    pub fn restart(&mut self) {
        if self.child.is_some() {
            self.stop();
        }
        self.spawn();
    }

    /// The server's process id (while it runs).
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// The server process's CPU time so far (user + system, from `/proc/PID/stat`).
    pub fn cpu_time(&self) -> Duration {
        let pid = self.pid().expect("server running");
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("/proc stat");
        // fields after the command name (which is in parentheses): utime is the 14th field
        let rest = stat.rsplit_once(')').expect("stat format").1;
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let ticks: u64 =
            fields[11].parse::<u64>().expect("utime") + fields[12].parse::<u64>().expect("stime");
        // USER_HZ is 100 on Linux
        Duration::from_millis(ticks * 10)
    }

    /// Whether the process is still alive.
    pub fn is_running(&mut self) -> bool {
        match self.child.as_mut() {
            Some(c) => matches!(c.try_wait(), Ok(None)),
            None => false,
        }
    }
}

impl Drop for TestApp {
    fn drop(&mut self) {
        self.kill();
    }
}

// ---------------------------------------------------------------------------------------------
// Environment specs

/// A `dof`-link unit arm (width 0.2) and a square obstacle of side 0.8 centred at
/// `(dof - 0.5, 0)`: the straight arm along +x (q = 0) penetrates it, the folded-back arm
/// is far from it. Simulated oracle noise 0.05 seed 1; `hyperparameters` JSON or null.
pub fn small_spec(dof: usize, samples: usize, hyperparameters: Value) -> Value {
    let links: Vec<Value> = (0..dof)
        .map(|_| json!({"length": 1.0, "width": 0.2}))
        .collect();
    let c = dof as f64 - 0.5;
    json!({
        "robot": {"links": links},
        "obstacles": [{"polygon": [[c - 0.4, -0.4], [c + 0.4, -0.4], [c + 0.4, 0.4], [c - 0.4, 0.4]]}],
        "oracle": {"kind": "simulated", "noise_std": 0.05, "seed": 1},
        "model": {"kernel": "fk", "hyperparameters": hyperparameters},
        "training": {"samples": samples, "seed": 7}
    })
}

/// Fixed hyperparameters for the FK kernel on unit links (no fit needed).
pub fn fixed_hyper() -> Value {
    json!({"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.05, "mean": 1.0})
}

/// `small_spec` with fixed hyperparameters: created quickly, no likelihood fit.
pub fn quick_spec(dof: usize, samples: usize) -> Value {
    small_spec(dof, samples, fixed_hyper())
}

/// `small_spec`'s arm, obstacle and oracle with a workspace field model: `smoothing` a
/// number or null (cross-validated), the resolution chosen by the service.
pub fn field_spec(dof: usize, samples: usize, smoothing: Value) -> Value {
    let mut spec = small_spec(dof, samples, Value::Null);
    spec["model"] = json!({"kind": "field", "resolution": null, "smoothing": smoothing});
    spec
}

/// `field_spec` with a given smoothing: created quickly, no cross-validation of it.
pub fn quick_field_spec(dof: usize, samples: usize) -> Value {
    field_spec(dof, samples, json!(1e-4))
}

/// A spec builder taking `(dof, samples)`.
pub type SpecBuilder = fn(usize, usize) -> Value;

/// The two model kinds' quick specs, by name: what the tests that must hold for every kind
/// run over.
pub fn quick_specs_of_every_kind() -> [(&'static str, SpecBuilder); 2] {
    [("gp", quick_spec), ("field", quick_field_spec)]
}

/// Every document of a YAML text as JSON (mapping keys as strings; YAML's own parser,
/// yaml-rust2). Panics with `what` on a syntax error.
pub fn yaml_documents(text: &str, what: &str) -> Vec<Value> {
    fn json(y: &yaml_rust2::Yaml) -> Value {
        use yaml_rust2::Yaml;
        match y {
            Yaml::Real(r) => y
                .as_f64()
                .map_or_else(|| Value::String(r.clone()), |x| json!(x)),
            Yaml::Integer(i) => json!(i),
            Yaml::String(s) => json!(s),
            Yaml::Boolean(b) => json!(b),
            Yaml::Array(a) => Value::Array(a.iter().map(json).collect()),
            Yaml::Hash(h) => Value::Object(
                h.iter()
                    .map(|(k, v)| {
                        let key = match json(k) {
                            Value::String(s) => s,
                            other => other.to_string(),
                        };
                        (key, json(v))
                    })
                    .collect(),
            ),
            Yaml::Null | Yaml::Alias(_) | Yaml::BadValue => Value::Null,
        }
    }
    yaml_rust2::YamlLoader::load_from_str(text)
        .unwrap_or_else(|e| panic!("{what} does not parse as YAML: {e}"))
        .iter()
        .map(json)
        .collect()
}

/// The repository's root (the workspace), where `examples/`, `proto/` and `deploy/` live.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The paper's 7-DOF environment of `examples/paper_environment.json`.
pub fn paper_spec() -> Value {
    let text = std::fs::read_to_string(repo_root().join("examples/paper_environment.json"))
        .expect("examples/paper_environment.json");
    serde_json::from_str(&text).expect("paper_environment.json is JSON")
}

/// `n` configurations for a `dof`-link arm, deterministic in `seed`, uniform in [-pi, pi].
pub fn configurations(dof: usize, n: usize, seed: u64) -> Vec<Vec<f64>> {
    clearance_core::sampling::uniform_configurations(
        &clearance_core::scenario::paper_arm(dof),
        n,
        seed,
    )
}

/// The noise-free signed distance of `small_spec(dof, ..)`'s scene at `q`.
pub fn small_scene_distance(dof: usize, q: &[f64]) -> f64 {
    small_scene(dof).signed_distance(q)
}

/// The scene of `small_spec(dof, ..)`.
pub fn small_scene(dof: usize) -> clearance_core::geometry::Scene {
    let c = dof as f64 - 0.5;
    let obstacle = clearance_core::geometry::Obstacle::rectangle(0, [c, 0.0], [0.4, 0.4])
        .expect("square obstacle");
    clearance_core::geometry::Scene::new(clearance_core::scenario::paper_arm(dof), vec![obstacle])
}

// ---------------------------------------------------------------------------------------------
// JSON helpers

/// A JSON array of numbers as `Vec<f64>`; panics with the value otherwise.
#[track_caller]
pub fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| {
            x.as_f64()
                .unwrap_or_else(|| panic!("not a number: {x} in {v}"))
        })
        .collect()
}

/// A JSON array of arrays of numbers.
#[track_caller]
pub fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(floats)
        .collect()
}

/// A JSON array of strings.
#[track_caller]
pub fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| {
            x.as_str()
                .unwrap_or_else(|| panic!("not a string: {x}"))
                .to_string()
        })
        .collect()
}

/// `|a - b| <= tol * max(1, |a|, |b|)`.
pub fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * 1f64.max(a.abs()).max(b.abs())
}

/// `Phi^-1(confidence)`, computed independently of the crate by bisection on `erfc`.
pub fn z_for(confidence: f64) -> f64 {
    let cdf = |x: f64| 0.5 * statrs::function::erf::erfc(-x / std::f64::consts::SQRT_2);
    let (mut lo, mut hi) = (-40.0f64, 40.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) < confidence {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The payload of a chunked HTTP/1.1 body.
fn dechunk(mut body: &str) -> Option<String> {
    let mut out = String::new();
    loop {
        let (size, rest) = body.split_once("\r\n")?;
        let size = usize::from_str_radix(size.split(';').next()?.trim(), 16).ok()?;
        if size == 0 {
            return Some(out);
        }
        out.push_str(rest.get(..size)?);
        body = rest.get(size..)?.strip_prefix("\r\n")?;
    }
}
