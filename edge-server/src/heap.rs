//! The C allocator's settings for a long-running worker.
//!
//! Every photo allocates a few large buffers of its own size (decoded image, normalised
//! photo, ONNX tensors). glibc serves allocations above its mmap threshold with `mmap`, but
//! raises that threshold to the size of each mapped block it frees, so after the first
//! photos these buffers come from the heap, whose fragments are rarely given back; with one
//! heap arena per thread, Zenoh's and the engine's, a worker grew by ~16-18 MB a minute for
//! as long as it ran (soak, docs/BENCHMARKS.md). A fixed threshold and two arenas let it
//! settle within a minute or two and stay flat.

/// Blocks from this size up are mapped and unmapped on their own (glibc's initial value).
const MMAP_THRESHOLD: i32 = 128 * 1024;
/// Heap arenas shared by all threads.
const ARENA_MAX: i32 = 2;

/// Applies the settings to this process; a no-op where the C library is not glibc.
pub fn bound_heap_growth() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes the allocator's tunables; it takes the allocator's own
    // locks and may be called at any time from any thread.
    unsafe {
        for (param, value) in [
            (libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD),
            (libc::M_ARENA_MAX, ARENA_MAX),
        ] {
            if libc::mallopt(param, value) != 1 {
                tracing::warn!("mallopt({param}, {value}) refused");
            }
        }
    }
}
