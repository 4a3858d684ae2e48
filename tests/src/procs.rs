//! Helpers for the multi-process pipeline tests: a unique iceoryx2 prefix per test (its files
//! are removed on drop), child processes in guards that stop and reap them on drop, and waits
//! that always have a deadline.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

static NEXT_ID: AtomicU64 = AtomicU64::new(0);

/// A per-test iceoryx2 prefix and scratch directory; both are removed on drop.
#[derive(Debug)]
pub struct TestPipeline {
    /// The prefix handed to every child (`--prefix`).
    pub prefix: String,
    /// A scratch directory for config, truth, CSV and summary files.
    pub dir: PathBuf,
}

impl TestPipeline {
    /// A fresh prefix `it<pid>x<n>` and an empty scratch directory under the target dir.
    pub fn new(test: &str) -> Self {
        let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
        let prefix = format!("it{}x{id}", std::process::id());
        let dir = std::env::temp_dir().join(format!("swathclean-{prefix}-{test}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self { prefix, dir }
    }

    /// A path in the scratch directory.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Writes a service config with small blocks and a short silence deadline, returns its path.
    pub fn service_config(&self, block_pings: usize, overlap_pings: usize) -> PathBuf {
        self.service_config_with_silence(block_pings, overlap_pings, 500)
    }

    /// Writes a service config with small blocks and the given silence deadline, returns its path.
    pub fn service_config_with_silence(
        &self,
        block_pings: usize,
        overlap_pings: usize,
        sonar_silence_ms: u64,
    ) -> PathBuf {
        let path = self.path("service.toml");
        let text = format!(
            "[ipc]\nprefix = \"{}\"\n[swath]\nblock-pings = {block_pings}\noverlap-pings = {overlap_pings}\n\
             [timing]\nsonar-silence-ms = {sonar_silence_ms}\nhousekeeping-ms = 200\n",
            self.prefix
        );
        std::fs::write(&path, text).unwrap();
        path
    }

    /// Writes a small scene (JSON) for fake-sonar, returns its path.
    pub fn scene(&self, pings: usize, beams: usize, seed: u64) -> PathBuf {
        let scene = client::sim::SceneConfig {
            pings,
            beams,
            seed,
            ..Default::default()
        };
        let path = self.path("scene.json");
        std::fs::write(&path, serde_json::to_string(&scene).unwrap()).unwrap();
        path
    }
}

impl Drop for TestPipeline {
    fn drop(&mut self) {
        client::ports::remove_iceoryx2_files(&self.prefix);
        if std::thread::panicking() {
            // Keep the children's logs of a failed test for the post-mortem.
            eprintln!("logs of the failed test kept in {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// A child process that is stopped (SIGTERM, then SIGKILL) and reaped when dropped.
#[derive(Debug)]
pub struct ChildGuard {
    name: String,
    child: Option<Child>,
}

impl ChildGuard {
    /// Spawns `program args`, stdout and stderr into `<dir>/<name>.log`.
    pub fn spawn(name: &str, program: &str, args: &[String], dir: &Path) -> Self {
        let log = std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
        let child = Command::new(program)
            .args(args)
            .stdout(Stdio::from(log.try_clone().unwrap()))
            .stderr(Stdio::from(log))
            .env("RUST_LOG", "info")
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Self {
            name: name.to_string(),
            child: Some(child),
        }
    }

    /// Waits up to `timeout` for the child to exit by itself.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().expect("not yet reaped");
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                self.child = None;
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "{} did not exit within {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGKILL (a crash, no clean-up of its own) and reap, so that its node is seen dead.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Sends SIGTERM and returns at once (use `wait` to reap).
    pub fn terminate(&self) {
        if let Some(child) = &self.child {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
        }
    }

    /// SIGTERM, up to `grace` to exit, then SIGKILL; reaps and returns the exit status.
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        let mut child = self.child.take()?;
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = child.kill();
        child.wait().ok()
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(10));
    }
}

/// Polls `condition` every 50 ms until it holds; panics with `what` after `timeout`.
pub fn wait_for(what: &str, timeout: Duration, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !condition() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Strings from `&str`s, for argument lists.
pub fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_string()).collect()
}
