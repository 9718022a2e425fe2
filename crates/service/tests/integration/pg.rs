//! A throwaway PostgreSQL cluster for the tests of the shared store: `initdb` in a temporary
//! directory, the server on a free 127.0.0.1 port (its socket in the same directory), stopped
//! and removed when the [`Cluster`] is dropped. No mocks: the real server of the Debian package.
//!
//! The server binaries are found in `$CLEARANCE_PG_BIN`, else `pg_config --bindir`, else the
//! newest `/usr/lib/postgresql/*/bin` (where Debian's `postgresql` package puts them). The
//! server refuses to run as root: as root, every server command runs as the `postgres` system
//! user (which the Debian package creates) through `runuser`, over a directory given to it.
//!
//! Without PostgreSQL, [`Cluster::start`] prints why and returns `None` (the test passes
//! without running), except under `CI=true`, where that is a failure.

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

/// The superuser the clusters are made with (and the user of every URL).
pub const USER: &str = "clearance";

/// A running PostgreSQL cluster of one test.
pub struct Cluster {
    dir: tempfile::TempDir,
    bin: PathBuf,
    port: u16,
    run_as: Option<String>,
}

/// Where the server binaries are, if anywhere.
fn find_bin() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("CLEARANCE_PG_BIN") {
        return Some(PathBuf::from(dir));
    }
    if let Ok(out) = Command::new("pg_config").arg("--bindir").output() {
        let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
        if out.status.success() && dir.join("initdb").exists() {
            return Some(dir);
        }
    }
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let version = e.file_name().to_string_lossy().parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").exists().then_some((version, bin))
        })
        .collect();
    versions.sort();
    versions.pop().map(|(_, bin)| bin)
}

/// The numeric output of `id ARGS`.
fn id(args: &[&str]) -> Option<u32> {
    let out = Command::new("id").args(args).output().ok()?;
    String::from_utf8_lossy(&out.stdout).trim().parse().ok()
}

/// Returns `None` after printing why this test does not run; panics instead under `CI=true`.
fn unavailable(test: &str, why: &str) -> Option<Cluster> {
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{test}: PostgreSQL is required under CI=true: {why}");
    }
    eprintln!("skipping {test}: {why} (install the postgresql package, or set CLEARANCE_PG_BIN)");
    None
}

impl Cluster {
    /// A fresh cluster, started; `None` when PostgreSQL is not installed (outside CI).
    pub fn start(test: &str) -> Option<Cluster> {
        let Some(bin) = find_bin() else {
            return unavailable(test, "no PostgreSQL server binaries found");
        };
        let dir = tempfile::Builder::new()
            .prefix("clearance-pg-")
            .tempdir()
            .expect("temporary directory");
        let run_as = if id(&["-u"]) == Some(0) {
            let (Some(uid), Some(gid)) = (id(&["-u", "postgres"]), id(&["-g", "postgres"])) else {
                return unavailable(test, "running as root and there is no `postgres` user");
            };
            std::os::unix::fs::chown(dir.path(), Some(uid), Some(gid)).expect("chown");
            Some("postgres".to_string())
        } else {
            None
        };
        let mut cluster = Cluster {
            dir,
            bin,
            port: 0,
            run_as,
        };
        let data = cluster.data();
        let data = data.to_str().expect("utf-8 path");
        cluster.run(
            "initdb",
            &[
                "-D",
                data,
                "-A",
                "trust",
                "-U",
                USER,
                "-E",
                "UTF8",
                "--no-sync",
            ],
        );
        for attempt in 0.. {
            cluster.port = free_port();
            if cluster.try_start() {
                break;
            }
            assert!(
                attempt < 3,
                "PostgreSQL did not start:\n{}",
                cluster.server_log()
            );
        }
        Some(cluster)
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn command(&self, program: &str) -> Command {
        let path = self.bin.join(program);
        match &self.run_as {
            Some(user) => {
                let mut c = Command::new("runuser");
                c.args(["-u", user, "--"]).arg(path);
                c
            }
            None => Command::new(path),
        }
    }

    /// Runs a server binary to success, panicking with its output otherwise.
    fn run(&self, program: &str, args: &[&str]) {
        let out = self
            .command(program)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("running {program}: {e}"));
        assert!(
            out.status.success(),
            "{program} {args:?} failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn try_start(&self) -> bool {
        let dir = self.dir.path().to_str().expect("utf-8 path");
        let options = format!(
            "-p {} -k {dir} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200",
            self.port
        );
        let data = self.data();
        let log = self.dir.path().join("server.log");
        self.command("pg_ctl")
            .arg("-D")
            .arg(&data)
            .arg("-l")
            .arg(&log)
            .args(["-w", "-t", "60", "-o", &options, "start"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    }

    /// The server's log so far.
    pub fn server_log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default()
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// A new, empty database; its URL.
    pub fn database(&self, name: &str) -> String {
        let port = self.port.to_string();
        self.run(
            "createdb",
            &["-h", "127.0.0.1", "-p", &port, "-U", USER, name],
        );
        self.url(name)
    }

    /// The URL of database `name`.
    pub fn url(&self, name: &str) -> String {
        format!("postgres://{USER}@127.0.0.1:{}/{name}", self.port)
    }

    /// Stops the server (`fast`: open connections are closed at once).
    pub fn stop(&self) {
        let data = self.data();
        self.run(
            "pg_ctl",
            &[
                "-D",
                data.to_str().expect("path"),
                "-m",
                "fast",
                "-w",
                "stop",
            ],
        );
    }

    /// Serves TLS with `cert_pem` and `key_pem` from now on (restarting the server), logging
    /// every connection; with `only`, plain connections over TCP are refused.
    pub fn enable_tls(&self, cert_pem: &str, key_pem: &str, only: bool) {
        let data = self.data();
        let owner = self.run_as.as_ref().map(|_| {
            (
                id(&["-u", "postgres"]).expect("uid"),
                id(&["-g", "postgres"]).expect("gid"),
            )
        });
        let write = |name: &str, text: &str, mode: u32| {
            use std::os::unix::fs::PermissionsExt;
            let path = data.join(name);
            std::fs::write(&path, text).expect("write a server file");
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("chmod");
            if let Some((uid, gid)) = owner {
                std::os::unix::fs::chown(&path, Some(uid), Some(gid)).expect("chown");
            }
        };
        write("server.crt", cert_pem, 0o644);
        write("server.key", key_pem, 0o600);
        let conf = std::fs::read_to_string(data.join("postgresql.conf")).expect("conf");
        write(
            "postgresql.conf",
            &format!("{conf}\nssl = on\nlog_connections = on\n"),
            0o600,
        );
        if only {
            let hba = "local all all trust\nhostssl all all 127.0.0.1/32 trust\n\
                       hostnossl all all 127.0.0.1/32 reject\n";
            write("pg_hba.conf", hba, 0o600);
        }
        self.stop();
        self.restart();
    }

    /// Starts the stopped server again, on the same port.
    pub fn restart(&self) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !self.try_start() {
            assert!(
                Instant::now() < deadline,
                "PostgreSQL did not start again:\n{}",
                self.server_log()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let data = self.data();
        let _ = self
            .command("pg_ctl")
            .arg("-D")
            .arg(&data)
            .args(["-m", "immediate", "-w", "stop"])
            .output();
    }
}

/// A port nobody listens on now.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}
