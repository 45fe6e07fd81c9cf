//! What a test needs beyond the repository, and the skip when it is not
//! there: a fresh clone has no `../shared`, and may lack COLMAP 3.8, the
//! pycolmap 4.2.1 environment or a Slurm cluster. A test missing one writes one line naming
//! what is missing and how to get it, and returns without checking
//! anything. Under `.ci/run`, which provides them all, [`REQUIRE_ALL`] is
//! set and a missing requirement fails the test instead, so CI never
//! passes by skipping.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Set (to any value) by `.ci/run`: every requirement must be met.
pub const REQUIRE_ALL: &str = "RDD_COLMAP_TESTS_REQUIRE_ALL";

#[derive(Clone, Copy, Debug)]
pub enum Need {
    /// `../shared` beside the repository (parity fixtures, real images).
    Shared,
    /// COLMAP 3.8's `colmap` on PATH.
    Colmap,
    /// pycolmap 4.2.1 in `.venv-colmap`.
    Pycolmap,
    /// A Slurm cluster that takes jobs (`sinfo` answers, a node is up).
    Slurm,
}

impl Need {
    /// `None` when met, else what is missing and how to get it.
    fn missing(self) -> Option<String> {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        let install = "`bash .ci/install-colmap.sh` installs it";
        match self {
            Need::Shared => {
                let shared = repo.join("../shared");
                (!shared.join("parity").is_dir()).then(|| {
                    format!(
                        "{} (the project's parity fixtures and image sets) is not beside the repository; place it there",
                        shared.display()
                    )
                })
            }
            Need::Colmap => {
                let found = Command::new("colmap").arg("help").output().is_ok_and(|o| o.status.success());
                (!found).then(|| format!("COLMAP 3.8 (`colmap`) is not on PATH; {install}"))
            }
            Need::Slurm => {
                let up = Command::new("sinfo").args(["-h", "-o", "%t"]).output().is_ok_and(|o| {
                    o.status.success() && String::from_utf8_lossy(&o.stdout).lines().any(|s| ["idle", "mix", "alloc"].contains(&s.trim()))
                });
                (!up).then(|| {
                    "no Slurm cluster answers (`sinfo`); `bash .ci/start-slurm.sh` makes this machine a one-node cluster".to_string()
                })
            }
            Need::Pycolmap => {
                let python = pycolmap_python();
                (!python.exists()).then(|| format!("pycolmap 4.2.1 ({}) is missing; {install}", python.display()))
            }
        }
    }
}

/// The Python of the pycolmap environment.
pub fn pycolmap_python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-colmap/bin/python")
}

/// Whether every one of `needs` is met. If not, the test should return at
/// once: this has written the skip line (straight to stderr, past the test
/// harness's capture), or panicked where [`REQUIRE_ALL`] is set.
pub fn met(needs: &[Need]) -> bool {
    let missing: Vec<String> = needs.iter().filter_map(|n| n.missing()).collect();
    if missing.is_empty() {
        return true;
    }
    let thread = std::thread::current();
    let test = thread.name().unwrap_or("a test");
    let reason = missing.join("; ");
    assert!(std::env::var_os(REQUIRE_ALL).is_none(), "{test}: {reason} ({REQUIRE_ALL} is set: nothing may be skipped)");
    let _ = writeln!(std::io::stderr().lock(), "skipped {test}: {reason}");
    false
}
