//! Runtime CPU dispatch for the extractor's hot loops, without `unsafe`: pulp
//! (`pulp::Arch::dispatch`) compiles a [`pulp::WithSimd`] operation a second time with
//! AVX2/FMA enabled and runs that version when the CPU has them (the portable x86-64 build
//! only assumes SSE2). Plain slice loops inlined into the operation are then auto-vectorised
//! with 32-byte lanes.
//!
//! The body must be inlined all the way into pulp's target-feature function: each operation
//! is a struct of the arguments whose `with_simd` is `#[inline(always)]` and calls only
//! `#[inline(always)]` functions (a closure is not enough: rustc does not inline it there).

/// Runs `operation` compiled for the best instruction set the CPU offers.
#[inline(always)]
pub fn dispatch<Op: pulp::WithSimd>(operation: Op) -> Op::Output {
    pulp::Arch::new().dispatch(operation)
}
