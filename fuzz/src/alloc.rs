//! The capping global allocator: every heap allocation of a process that links this crate goes
//! through [`ALLOCATOR`], which refuses one that would take the live total past its limit. A
//! refused allocation ends the process (`memory allocation of N bytes failed`, then abort), so
//! an over-allocation is loud even where nothing catches it (AFL++, CI).
//!
//! What it cannot see: memory that C and C++ libraries take with their own `malloc` (libtorch's
//! tensor storage, zstd's contexts). The bounds are about the Rust side of each decoder.

use std::alloc::System;

use cap::Cap;

/// The allocator. No limit until [`limited`] sets one.
#[global_allocator]
pub static ALLOCATOR: Cap<System> = Cap::new(System, usize::MAX);

/// Runs `f` with at most `bound` bytes of heap on top of what is live now; the limit is lifted
/// again afterwards, also when `f` panics.
pub fn limited<R>(bound: usize, f: impl FnOnce() -> R) -> R {
    struct Lift;
    impl Drop for Lift {
        fn drop(&mut self) {
            // Raising the limit cannot fail (only lowering it below the live total can).
            let _ = ALLOCATOR.set_limit(usize::MAX);
        }
    }
    let limit = ALLOCATOR.allocated().saturating_add(bound);
    // Lowering fails only when `limit` is below the live total, which it is not by
    // construction; if another thread raced us there, running unlimited is the safe side.
    let _ = ALLOCATOR.set_limit(limit);
    let _lift = Lift;
    f()
}

/// Bytes live on the Rust heap now.
pub fn allocated() -> usize {
    ALLOCATOR.allocated()
}
