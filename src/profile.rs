//! Optional wall-clock breakdown of extraction stages (`--profile`).
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static ENABLED: AtomicBool = AtomicBool::new(false);
static TOTALS: Mutex<BTreeMap<&'static str, Duration>> = Mutex::new(BTreeMap::new());

/// Start recording stage times.
pub fn enable() {
    ENABLED.store(true, Ordering::Relaxed);
}

/// Run `f`, adding its wall time to `stage` when profiling is on.
pub fn stage<T>(name: &'static str, f: impl FnOnce() -> T) -> T {
    if !ENABLED.load(Ordering::Relaxed) {
        return f();
    }
    let start = Instant::now();
    let out = f();
    *TOTALS.lock().expect("profile lock").entry(name).or_default() += start.elapsed();
    out
}

/// The recorded totals, by stage name.
pub fn totals() -> Vec<(&'static str, Duration)> {
    TOTALS.lock().expect("profile lock").iter().map(|(k, v)| (*k, *v)).collect()
}
