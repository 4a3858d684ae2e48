//! The shipped config files load, so they cannot rot (issue 7), and `swathclean serve --check`
//! accepts them and refuses a bad file with the reason.

use shared::config::{IpcConfig, ServiceConfig};
use std::path::{Path, PathBuf};
use std::process::Command;

const SERVICE: &str = env!("CARGO_BIN_EXE_it-service");

fn deploy(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/config")
        .join(name)
}

#[test]
fn shipped_service_toml_is_the_defaults_plus_the_shipped_iceoryx2_file() {
    let config = ServiceConfig::load(&deploy("service.toml")).unwrap();
    // The relative path is resolved beside service.toml, not in the working directory.
    assert_eq!(config.ipc.iceoryx2_config, deploy("iceoryx2.toml"));
    let defaults = ServiceConfig {
        ipc: IpcConfig {
            iceoryx2_config: deploy("iceoryx2.toml"),
            ..IpcConfig::default()
        },
        ..ServiceConfig::default()
    };
    assert_eq!(config, defaults);
}

#[test]
fn shipped_iceoryx2_toml_loads() {
    let ipc = IpcConfig {
        iceoryx2_config: deploy("iceoryx2.toml"),
        ..IpcConfig::with_prefix("itcfg")
    };
    let config = ipc.iceoryx2_config().unwrap();
    assert_eq!(config.global.prefix.to_string(), "itcfg_");
}

/// Runs `serve --config FILE --check`; returns (exit success, stderr).
fn check(config: &Path) -> (bool, String) {
    let out = Command::new(SERVICE)
        .args(["serve", "--check", "--config"])
        .arg(config)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn serve_check_accepts_the_shipped_config() {
    let (ok, stderr) = check(&deploy("service.toml"));
    assert!(ok, "{stderr}");
}

#[test]
fn serve_check_refuses_a_bad_config_with_the_reason() {
    let dir = std::env::temp_dir().join(format!("swathclean-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        ("typo.toml", "[swath]\nblock-ping = 64\n", "block-ping"),
        ("range.toml", "[workers]\ncount = 0\n", "workers.count"),
        (
            "overlap.toml",
            "[swath]\nblock-pings = 8\noverlap-pings = 8\n",
            "swath.overlap-pings",
        ),
        (
            "ice.toml",
            "[ipc]\niceoryx2-config = \"missing.toml\"\n",
            "missing.toml",
        ),
    ];
    for (name, text, reason) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let (ok, stderr) = check(&path);
        assert!(!ok, "{name} was accepted");
        assert!(
            stderr.contains(reason),
            "{name}: {stderr:?} does not name {reason:?}"
        );
    }
    let (ok, stderr) = check(&dir.join("absent.toml"));
    assert!(!ok && stderr.contains("absent.toml"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A config whose queues cannot fit in the memory budget, or whose timers are absurd, is
/// refused by `--check` naming the settings; the default budget is the unit's `MemoryMax`.
#[test]
fn serve_check_refuses_configs_that_cannot_work() {
    let dir = std::env::temp_dir().join(format!("swathclean-cannot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        (
            "memory.toml",
            "[swath]\nblock-pings = 4096\n[workers]\nqueue-depth = 1024\n",
            "above workers.memory-budget-mib = 2048",
        ),
        (
            "budget.toml",
            "[workers]\nmemory-budget-mib = 512\n",
            "workers.memory-budget-mib = 512",
        ),
        (
            "housekeeping.toml",
            "[timing]\nhousekeeping-ms = 86400000\n",
            "timing.housekeeping-ms",
        ),
        (
            "silence.toml",
            "[timing]\nsonar-silence-ms = 86400000\n",
            "timing.sonar-silence-ms",
        ),
        (
            "deadline.toml",
            "[workers]\nblock-deadline-ms = 86400000\n",
            "workers.block-deadline-ms",
        ),
    ];
    for (name, text, reason) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let (ok, stderr) = check(&path);
        assert!(!ok, "{name} was accepted");
        assert!(
            stderr.contains(reason),
            "{name}: {stderr:?} does not name {reason:?}"
        );
    }
    let unit =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd/swathclean.service");
    let text = std::fs::read_to_string(&unit).unwrap();
    assert!(
        text.contains("MemoryMax=2G"),
        "the unit's MemoryMax changed"
    );
    assert_eq!(
        shared::config::WorkerConfig::default().memory_budget_mib,
        2048
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The service unit starts the service with the malloc setting the service documents
/// (`service::run::MALLOC_ARENA_MAX`; `serve` warns at start without it).
#[test]
fn the_service_unit_sets_the_malloc_arena_limit() {
    let unit =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd/swathclean.service");
    let text = std::fs::read_to_string(&unit).unwrap();
    let (var, value) = service::run::MALLOC_ARENA_MAX;
    let line = format!("Environment={var}={value}");
    assert!(
        text.lines().any(|l| l.trim() == line),
        "{} lacks `{line}`",
        unit.display()
    );
}

/// Issue 26: an error is printed once on stderr, without colour codes when stderr is not a
/// terminal, and the OS's or the TOML parser's message is not repeated.
#[test]
fn errors_are_printed_once_plainly_without_repeating_their_cause() {
    let dir = std::env::temp_dir().join(format!("swathclean-msg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[swath]\nblock-ping = 64\n").unwrap();
    let missing_log = dir.join("absent.log");
    let args = |list: &[&str]| list.iter().map(|s| (*s).to_string()).collect::<Vec<_>>();
    let runs = [
        (
            args(&[
                "serve",
                "--config",
                dir.join("absent.toml").to_str().unwrap(),
            ]),
            "No such file or directory",
        ),
        (
            args(&["serve", "--config", bad.to_str().unwrap()]),
            "unknown field",
        ),
        (
            args(&[
                "replay",
                missing_log.to_str().unwrap(),
                "--prefix",
                "msgcheck",
            ]),
            "No such file or directory",
        ),
    ];
    for (argv, cause) in runs {
        let out = std::process::Command::new(SERVICE)
            .args(&argv)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{argv:?}");
        assert!(
            !stderr.contains('\u{1b}'),
            "colour codes in a file: {stderr:?}"
        );
        assert_eq!(
            stderr.lines().filter(|l| l.contains("swathclean:")).count(),
            1,
            "printed once: {stderr:?}"
        );
        assert_eq!(
            stderr.matches(cause).count(),
            1,
            "{cause:?} once: {stderr:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn shipped_kongsberg_toml_is_the_defaults_and_the_driver_checks_it() {
    use shared::config::kongsberg::KongsbergConfig;
    let config = KongsbergConfig::load(&deploy("kongsberg.toml")).unwrap();
    let defaults = KongsbergConfig {
        ipc: IpcConfig {
            iceoryx2_config: deploy("iceoryx2.toml"),
            ..IpcConfig::default()
        },
        ..KongsbergConfig::default()
    };
    assert_eq!(config, defaults);

    let driver = |config: &Path| {
        let out = Command::new(env!("CARGO_BIN_EXE_it-kongsberg"))
            .args(["--check", "--config"])
            .arg(config)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        (out.status.success(), stderr)
    };
    let (ok, stderr) = driver(&deploy("kongsberg.toml"));
    assert!(ok, "{stderr}");
    // A typo is refused naming the file, the key and the line, once.
    let dir = std::env::temp_dir().join(format!("swathclean-kongsberg-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("typo.toml");
    std::fs::write(&bad, "[udp]\nport = 7000\nprot = 7001\n").unwrap();
    let (ok, stderr) = driver(&bad);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!ok, "a typo is refused");
    for want in ["typo.toml", "prot", "line 3"] {
        assert!(stderr.contains(want), "{want:?} not in {stderr}");
    }
    assert_eq!(
        stderr.matches("swathclean-kongsberg:").count(),
        1,
        "{stderr}"
    );
}
