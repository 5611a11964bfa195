//! Thin entry point: parse the command line and hand over to the library.

// glibc malloc returns the large per-op tensors to the OS and faults them back
// in on the next op (millions of page faults per frame); mimalloc, told to
// keep freed memory mapped (graspd::alloc), reuses them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    graspd::alloc::keep_freed_memory();
    graspd::cli::main()
}
