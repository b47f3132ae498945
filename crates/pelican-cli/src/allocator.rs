//! glibc malloc settings for model work, applied once at start-up.
//!
//! Every candle op allocates its output, and a training step or a rollout frees and allocates
//! the same large activation buffers again and again. With glibc's defaults, freed memory at
//! the top of the heap is handed back to the kernel and faulted in (zeroed) again on the next
//! step: page faults and `clear_page` took about a quarter of a pixel-model training step when
//! profiled, and keeping the pages made the step 1.4x cheaper in CPU time
//! (docs/benchmarks.md). So the process keeps up to 1 GiB of freed heap, grows the heap in
//! 256 MiB steps (untouched pages cost nothing), and serves buffers up to 32 MiB (glibc's
//! largest allowed threshold) from the heap rather than from fresh mappings.
//!
//! A user who sets any `MALLOC_*` variable or `GLIBC_TUNABLES` keeps their own settings.

/// Applies the settings above unless the environment already tunes malloc.
pub fn tune_for_model_work() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let user_tuned = std::env::vars_os().any(|(key, _)| {
            let key = key.to_string_lossy();
            key.starts_with("MALLOC_") || key == "GLIBC_TUNABLES"
        });
        if user_tuned {
            return;
        }
        // SAFETY: mallopt only changes allocator parameters; it is called before any other
        // thread exists, and a refused value (return 0) leaves glibc's default in place.
        #[allow(unsafe_code)]
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
            libc::mallopt(libc::M_TOP_PAD, 256 << 20);
        }
    }
}
