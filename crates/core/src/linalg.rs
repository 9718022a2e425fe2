//! The small dense linear algebra under the kernels and the GP: a vectorisable dot product, a
//! safe matrix product, and the run-time choice of instruction set that every hot loop of the
//! crate goes through. Nothing here knows about kernels or models; [`crate::kernel`] and
//! [`crate::gp`] both build on it.
//!
//! # Instruction sets chosen at run time
//!
//! The crate is built for the target's baseline (for x86-64: SSE2, no FMA), so that a binary
//! runs on any CPU of its architecture. The hot loops (kernel rows, the triangular solves,
//! [`dot`]) are each written once as an `#[inline(always)]` function generic over an
//! *instruction-set level* `I: Isa` and compiled several times by the `dispatch!` macro:
//!
//! | level | CPU features | `I::mul_add(a, b, c)` |
//! |---|---|---|
//! | `Baseline` | the target's own (x86-64: SSE2) | `a * b + c`, two roundings |
//! | `Avx2` | `avx2`, `fma` (x86-64-v3) | one fused instruction |
//! | `Avx512` | `avx512f`, `avx512vl`, `avx512dq`, `avx512cd`, `avx512bw`, `avx2`, `fma` (x86-64-v4) | one fused instruction |
//!
//! Each non-baseline copy is a `#[target_feature(enable = ...)]` trampoline into which the
//! generic body (and everything it calls, which must be inlined too) is inlined, so the
//! compiler vectorises it with that level's registers and instructions. The level is detected
//! once per process with `is_x86_feature_detected!` and cached in an atomic; a call then costs
//! one relaxed load and one indirect-free branch. On other architectures only `Baseline`
//! exists.
//!
//! The multiply-add is part of the level, not a `cfg!`: `f64::mul_add` without FMA in the
//! instruction set is a slow library call (about 25x slower in the FK row), and with FMA it is
//! one instruction, so a body must know which copy it is compiled into. That is also why a plain
//! "compile this function for several targets" attribute (the `multiversion` crate) would not
//! be enough on its own, and why no SIMD-abstraction crate (`pulp`) is used: the loops are
//! written as plain scalar code over fixed-size arrays, which LLVM vectorises at every level,
//! and the only level-dependent operation is the multiply-add. Measured side by side on this
//! project's machine, the dispatched build is as fast as a `-C target-cpu=native` build, and
//! one binary runs on every x86-64.
//!
//! **Numerics.** A level never reorders a sum: every copy performs the same IEEE operations in
//! the same order, the FMA levels fuse exactly the multiply-adds written as `I::mul_add`, and
//! `Avx2` and `Avx512` give bit-identical results (the old native build did the same
//! operations, so its results are reproduced bit for bit on this machine). `Baseline` rounds
//! each written multiply-add twice, which moves results by about one unit in the last place
//! per operation. A process never changes level, so the same binary on the same machine
//! always gives the same bits; no reduction depends on the thread count.
//!
//! **Forcing a lower level.** The environment variable `CLEARANCE_SIMD` (`baseline`, `avx2`
//! or `avx512`), read once when the level is first needed, caps the level (it never raises it
//! above what the CPU has; other values are ignored). `CLEARANCE_SIMD=baseline cargo test`
//! runs the whole suite through the baseline copies. Unit tests can also run a closure at any
//! level the CPU supports, on the current thread (`linalg::at_level`, test builds only).
//!
//! # Dispatching a new hot loop
//!
//! 1. Write the loop once as a free function generic over `I: Isa`, marked
//!    `#[inline(always)]`, with every multiply-add that should be fused written as
//!    `I::mul_add(a, b, c)` (never `f64::mul_add`, never `linalg::fma`). Helpers it calls
//!    must be `#[inline(always)]` generic functions too (for example `dot_in`), so they are
//!    compiled into the same copy; a call to a non-inlined function runs at the baseline.
//!    Fixed-size blocks (`[f64; 16]` accumulators, `chunks_exact`) vectorise best; keep sums
//!    in a fixed order so that results do not depend on the level beyond fusing.
//! 2. Generate the dispatched entry point with the macro, giving the signature (plain
//!    `name: Type` parameters, elided lifetimes are fine) and the generic body:
//!
//!    ```ignore
//!    /// Values of the cubic B-spline at `points` (the field model's hot loop).
//!    #[inline(always)]
//!    fn spline_values_in<I: Isa>(coefficients: &[f64], points: &[f64], out: &mut [f64]) {
//!        for (o, &t) in out.iter_mut().zip(points) {
//!            // ... I::mul_add(w, c, acc) ...
//!        }
//!    }
//!    crate::linalg::dispatch! {
//!        /// Values of the cubic B-spline at `points`.
//!        pub(crate) fn spline_values(coefficients: &[f64], points: &[f64], out: &mut [f64])
//!            = spline_values_in;
//!    }
//!    ```
//!
//!    A method calls the generated free function (`fn row(&self, ..) { kernel_row(self, ..) }`).
//!    Dispatch at the level of a whole loop (one configuration's 140 spline points, one
//!    kernel row), not per element: each call through the macro is a real call.
//! 3. Test the copies against each other: for each `level` in `Level::supported()`, run the
//!    entry point inside `linalg::at_level(level, || ...)` and compare with the `Baseline`
//!    result (see the tests of this module and of [`crate::kernel`]).
//!
//! No new `unsafe` is needed: the only `unsafe` is inside the macro, where a trampoline is
//! called after the level's features were detected.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction-set level that the hot loops are compiled for; ordered from the least to the
/// most capable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(crate) enum Level {
    /// The target's baseline instruction set; multiply-adds are not fused.
    Baseline = 1,
    /// AVX2 and FMA (x86-64-v3).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx2 = 2,
    /// AVX-512 F/VL/DQ/CD/BW with AVX2 and FMA (x86-64-v4).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx512 = 3,
}

/// The level of this process, `0` until first detected.
static LEVEL: AtomicU8 = AtomicU8::new(0);

impl Level {
    /// Every level, lowest first.
    pub(crate) const ALL: [Level; 3] = [Level::Baseline, Level::Avx2, Level::Avx512];

    /// The name used by `CLEARANCE_SIMD`.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Level::Baseline => "baseline",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    /// The highest level the CPU supports.
    fn hardware() -> Level {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            let avx2 = has!("avx2") && has!("fma");
            if avx2
                && has!("avx512f")
                && has!("avx512vl")
                && has!("avx512dq")
                && has!("avx512cd")
                && has!("avx512bw")
            {
                return Level::Avx512;
            }
            if avx2 {
                return Level::Avx2;
            }
        }
        Level::Baseline
    }

    /// The levels this CPU can run, lowest first.
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn supported() -> impl Iterator<Item = Level> {
        let top = Level::hardware();
        Level::ALL.into_iter().filter(move |l| *l <= top)
    }

    /// The level the dispatched loops use in this process: the CPU's, capped by the
    /// `CLEARANCE_SIMD` environment variable, detected once. (In test builds, [`at_level`]
    /// sets it for the current thread.)
    #[inline]
    pub(crate) fn current() -> Level {
        #[cfg(test)]
        if let Some(level) = TEST_LEVEL.with(|c| c.get()) {
            return level;
        }
        match LEVEL.load(Ordering::Relaxed) {
            1 => Level::Baseline,
            2 => Level::Avx2,
            3 => Level::Avx512,
            _ => Level::detect(),
        }
    }

    /// The cap that a value of `CLEARANCE_SIMD` sets (none for a missing or unknown value).
    fn cap(value: Option<&str>) -> Level {
        value
            .and_then(|v| Level::ALL.into_iter().find(|l| l.name() == v.trim()))
            .unwrap_or(Level::Avx512)
    }

    #[cold]
    fn detect() -> Level {
        let cap = Level::cap(std::env::var("CLEARANCE_SIMD").ok().as_deref());
        let level = Level::hardware().min(cap);
        // every thread that races here computes the same value
        LEVEL.store(level as u8, Ordering::Relaxed);
        level
    }
}

#[cfg(test)]
thread_local! {
    static TEST_LEVEL: std::cell::Cell<Option<Level>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with the dispatched loops of the current thread at `level`, whatever
/// `CLEARANCE_SIMD` says (test builds only; loops that `f` hands to other threads, e.g.
/// through rayon, run at the process's level).
///
/// # Panics
/// When the CPU does not support `level`.
#[cfg(test)]
pub(crate) fn at_level<R>(level: Level, f: impl FnOnce() -> R) -> R {
    assert!(
        level <= Level::hardware(),
        "{level:?} is not supported here"
    );
    struct Restore(Option<Level>);
    impl Drop for Restore {
        fn drop(&mut self) {
            TEST_LEVEL.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(TEST_LEVEL.with(|c| c.replace(Some(level))));
    f()
}

/// What a hot loop needs to know about the instruction-set level it is compiled for: whether
/// a multiply-add is one fused instruction. Implemented by [`Baseline`], [`Avx2`] and
/// [`Avx512`]; see the module documentation.
pub(crate) trait Isa: Copy {
    /// How many `f64` one vector register of the level holds (2, 4 or 8): the natural lane
    /// count of loops vectorised across independent items (see `field::lanes`).
    const F64_LANES: usize;

    /// `a * b + c`: fused (one rounding) where the level has FMA, two roundings otherwise.
    fn mul_add(a: f64, b: f64, c: f64) -> f64;
}

/// The baseline level's marker: multiply-adds are a multiply and an add.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Baseline;

/// The AVX2 + FMA level's marker.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct Avx2;

/// The AVX-512 level's marker.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct Avx512;

impl Isa for Baseline {
    const F64_LANES: usize = 2;

    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

impl Isa for Avx2 {
    const F64_LANES: usize = 4;

    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}

impl Isa for Avx512 {
    const F64_LANES: usize = 8;

    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}

/// Defines a function that runs a generic `#[inline(always)]` body `body::<I: Isa>` compiled for
/// the best instruction-set level of this process (see the module documentation):
///
/// ```ignore
/// dispatch! {
///     /// Docs of the entry point.
///     pub(crate) fn name(a: &[f64], b: &mut [f64]) -> f64 = name_in;
/// }
/// ```
macro_rules! dispatch {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $body:ident;
    ) => {
        $(#[$attr])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(
                    enable = "avx512f,avx512vl,avx512dq,avx512cd,avx512bw,avx2,fma"
                )]
                unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $body::<$crate::linalg::Avx512>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $body::<$crate::linalg::Avx2>($($arg),*)
                }
                match $crate::linalg::Level::current() {
                    // SAFETY: `Level::current` returns `Avx512` only where `Level::hardware`
                    // (`is_x86_feature_detected!`) found every feature `avx512` is compiled
                    // with: `detect` caps at it, and `at_level` asserts it.
                    $crate::linalg::Level::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above, `Avx2` only where `avx2` and `fma` were detected.
                    $crate::linalg::Level::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::linalg::Level::Baseline => {}
                }
            }
            $body::<$crate::linalg::Baseline>($($arg),*)
        }
    };
}
pub(crate) use dispatch;

/// `a * b + c`, as one fused instruction where the *build target* has FMA; without FMA,
/// `mul_add` would be a slow library call, so it is not used. The crate's own loops do not use
/// this (the default build target has no FMA): they use the run-time level's `Isa::mul_add`.
#[inline(always)]
pub fn fma(a: f64, b: f64, c: f64) -> f64 {
    #[cfg(target_feature = "fma")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(target_feature = "fma"))]
    {
        a * b + c
    }
}

/// The body of [`dot`], for use inside other dispatched loops.
#[inline(always)]
pub(crate) fn dot_in<I: Isa>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut wide = [0.0; 32];
    let (ca, cb) = (a.chunks_exact(32), b.chunks_exact(32));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..32 {
            wide[k] = I::mul_add(x[k], y[k], wide[k]);
        }
    }
    let mut narrow = [0.0; 8];
    let (ca, cb) = (ra.chunks_exact(8), rb.chunks_exact(8));
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            narrow[k] = I::mul_add(x[k], y[k], narrow[k]);
        }
    }
    for k in 0..8 {
        narrow[k] += wide[k] + wide[k + 8] + wide[k + 16] + wide[k + 24];
    }
    narrow.iter().sum::<f64>() + ta.iter().zip(tb).map(|(x, y)| x * y).sum::<f64>()
}

dispatch! {
    /// A dot product with independent partial sums, so that it vectorises and the multiply-add
    /// latency is hidden: four 8-wide accumulators over 32-element chunks, then 8-element
    /// chunks, then a short scalar tail. Uneven lengths use the common prefix.
    pub fn dot(a: &[f64], b: &[f64]) -> f64 = dot_in;
}

/// `c (m x n) = beta c + alpha a (m x k) b (k x n)` on slices with explicit `(row, column)`
/// strides for `a` and `b` and a row stride for `c` (unit column stride), by `matrixmultiply`.
///
/// # Panics
/// When a stride is negative or a slice is too short for the dimensions and strides.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    (rsa, csa): (isize, isize),
    b: &[f64],
    (rsb, csb): (isize, isize),
    beta: f64,
    c: &mut [f64],
    rsc: isize,
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rows: usize, cols: usize, (rs, cs): (isize, isize)| {
        (rows - 1) * rs as usize + (cols.max(1) - 1) * cs as usize
    };
    assert!(rsa >= 0 && csa >= 0 && rsb >= 0 && csb >= 0 && rsc >= 0);
    assert!(k == 0 || (a.len() > last(m, k, (rsa, csa)) && b.len() > last(k, n, (rsb, csb))));
    assert!(c.len() > last(m, n, (rsc, 1)));
    // SAFETY: the assertions above show that every element addressed through the dimensions
    // and (non-negative) strides lies inside its slice; `c` is a distinct `&mut`, so it
    // aliases neither `a` nor `b`.
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            rsc,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `a * b + c` through the dispatcher, to see which copy ran.
    #[inline(always)]
    fn mul_add_in<I: Isa>(a: f64, b: f64, c: f64) -> f64 {
        I::mul_add(a, b, c)
    }
    dispatch! {
        fn mul_add(a: f64, b: f64, c: f64) -> f64 = mul_add_in;
    }

    #[test]
    fn every_supported_level_runs_its_own_copy() {
        // (1 + e)(1 - e) - 1 = -e^2 exactly; unfused, the product rounds to 1 and the sum to 0
        let e = 2f64.powi(-30);
        for level in Level::supported() {
            let got = at_level(level, || mul_add(1.0 + e, 1.0 - e, -1.0));
            let fused = level >= Level::Avx2;
            assert_eq!(got, if fused { -e * e } else { 0.0 }, "{level:?}");
        }
        assert!(Level::supported().any(|l| l == Level::Baseline));
        assert!(Level::current() <= Level::hardware());
        assert_eq!(at_level(Level::Baseline, Level::current), Level::Baseline);
    }

    #[test]
    fn the_environment_caps_the_level() {
        assert_eq!(Level::cap(Some("baseline")), Level::Baseline);
        assert_eq!(Level::cap(Some(" avx2 ")), Level::Avx2);
        assert_eq!(Level::cap(Some("avx512")), Level::Avx512);
        assert_eq!(Level::cap(Some("sse9")), Level::Avx512);
        assert_eq!(Level::cap(None), Level::Avx512);
        for l in Level::ALL {
            assert_eq!(Level::cap(Some(l.name())), l);
        }
    }

    #[test]
    fn dot_agrees_with_the_baseline_at_every_level() {
        for n in [0, 1, 7, 8, 9, 31, 32, 33, 40, 100, 257, 1000] {
            let a: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.11).cos() - 0.3).collect();
            let base = at_level(Level::Baseline, || dot(&a, &b));
            let scale: f64 = a.iter().zip(&b).map(|(x, y)| (x * y).abs()).sum();
            for level in Level::supported() {
                let got = at_level(level, || dot(&a, &b));
                assert!(
                    (got - base).abs() <= 1e-12 * scale.max(f64::MIN_POSITIVE),
                    "n = {n}, {level:?}: {got} vs {base}"
                );
                assert_eq!(got.to_bits(), at_level(level, || dot(&a, &b)).to_bits());
            }
        }
    }

    #[test]
    fn dot_matches_the_naive_sum_for_every_length() {
        for n in 0..100 {
            let a: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.11).cos()).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!(
                (dot(&a, &b) - naive).abs() <= 1e-12 * (1.0 + naive.abs()),
                "n = {n}"
            );
        }
        // uneven lengths use the common prefix
        assert_eq!(dot(&[1.0, 2.0, 3.0], &[4.0, 5.0]), 14.0);
    }

    #[test]
    fn gemm_multiplies_with_strides() {
        // a = [[1, 2], [3, 4]], b read transposed from [[5, 6], [7, 8]]
        let (a, b) = ([1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]);
        let mut c = [1.0; 4];
        gemm(2, 2, 2, 1.0, &a, (2, 1), &b, (1, 2), 2.0, &mut c, 2);
        assert_eq!(c, [2.0 + 17.0, 2.0 + 23.0, 2.0 + 39.0, 2.0 + 53.0]);
    }

    #[test]
    fn fma_is_a_multiply_add() {
        assert_eq!(fma(2.0, 3.0, 4.0), 10.0);
    }
}
