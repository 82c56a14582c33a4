//! The capping allocator is in force in every binary that links this crate: under
//! [`opg_fuzz::alloc::limited`] an allocation past the bound is refused (seen here through
//! `try_reserve`, which reports the refusal where a plain allocation would abort), and the
//! limit is lifted afterwards. No test harness: the limit is process-wide, and the harness's
//! own threads must not allocate against it.

fn main() {
    let (small, big) = opg_fuzz::alloc::limited(64 << 10, || {
        let mut small = Vec::<u8>::new();
        let mut big = Vec::<u8>::new();
        (
            small.try_reserve(1 << 10).is_ok(),
            big.try_reserve(1 << 20).is_ok(),
        )
    });
    assert!(small, "an allocation within the bound is served");
    assert!(!big, "an allocation past the bound is refused");
    let mut after = Vec::<u8>::new();
    assert!(
        after.try_reserve(1 << 20).is_ok(),
        "the limit is lifted afterwards"
    );
    println!("allocation cap: 1 passed, 0 failed");
}
