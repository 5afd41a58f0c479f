//! The GPU that tests share: one device per test binary, opened on first use (the render
//! crate's GPU tests, the tools' and the end-to-end tests).
//!
//! Every GPU test starts with `mrdome_render::skip_without_gpu!()`. Where no adapter exists it
//! returns early after one message saying why, unless `MRDOME_REQUIRE_GPU=1` (CI sets it),
//! where a missing GPU fails every GPU test instead. Where there is one, the test holds the
//! device to itself until it ends ([`exclusive`]): tests sharing one queue would otherwise wait
//! behind each other's frames, and a CPU rasteriser already uses every core for one of them.

use std::io::Write;
use std::sync::{Mutex, MutexGuard, OnceLock, PoisonError};

use crate::Gpu;

static GPU: OnceLock<Option<Gpu>> = OnceLock::new();

/// Whether a missing GPU is a failure (`MRDOME_REQUIRE_GPU=1`) rather than a skip.
fn required() -> bool {
    std::env::var("MRDOME_REQUIRE_GPU").is_ok_and(|v| v == "1")
}

/// The shared GPU, or `None` where there is none and none is required.
///
/// # Panics
/// With `MRDOME_REQUIRE_GPU=1` and no GPU.
pub fn shared() -> Option<&'static Gpu> {
    GPU.get_or_init(|| match Gpu::new_headless() {
        Ok(gpu) => Some(gpu),
        Err(err) if required() => panic!("MRDOME_REQUIRE_GPU=1, but no GPU opens: {err}"),
        Err(err) => {
            // Straight to stderr: the test harness captures eprintln! of tests that pass.
            let message = format!(
                "skipping the GPU tests: no GPU opens ({err}); install Mesa's lavapipe \
                 (deploy/install-deps.sh), or set MRDOME_REQUIRE_GPU=1 to fail instead\n"
            );
            std::io::stderr().write_all(message.as_bytes()).ok();
            None
        }
    })
    .as_ref()
}

/// The shared GPU, for a test that began with `skip_without_gpu!()`.
pub fn gpu() -> &'static Gpu {
    shared().expect("a GPU test begins with skip_without_gpu!()")
}

/// The shared GPU held by the calling test alone until the guard drops (`None` where there is
/// no GPU and none is required). A test that failed while holding it leaves it usable.
pub fn exclusive() -> Option<MutexGuard<'static, ()>> {
    static TURN: Mutex<()> = Mutex::new(());
    shared()?;
    Some(TURN.lock().unwrap_or_else(PoisonError::into_inner))
}

/// Returns from the test early where there is no GPU and none is required; otherwise holds the
/// shared GPU for the rest of the test.
#[macro_export]
macro_rules! skip_without_gpu {
    () => {
        let Some(_gpu_turn) = $crate::test_gpu::exclusive() else {
            return;
        };
    };
}
