//! The `gazegrasp` command line: flags become a validated plan, then it runs.

use std::process::ExitCode;

fn main() -> ExitCode {
    one_candle_thread();
    keep_freed_memory();
    match gazegrasp::cli::run(std::env::args_os()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", gazegrasp::cli::error_text(&e));
            ExitCode::from(2)
        }
    }
}

/// `demo`, `study` and `train` run GraspFormer's candle ops on one thread unless
/// `RAYON_NUM_THREADS` or `CANDLE_NUM_THREADS` says otherwise. In the study on two cores a
/// grasp detection took a median 71 ms with candle's two worker threads and 47 ms with one
/// (the same 36 trials, bit-identical outcomes), where `bench grasp`, back to back, is
/// faster with two (41 against 46 ms). Training the nano model at 64-pixel crops ran 170-210
/// crops a second on two threads alone and 250-280 on one, beside a second run on the other
/// core. Set here, first thing, while the process has no other thread to race the
/// environment with.
fn one_candle_thread() {
    let pipeline = std::env::args_os()
        .nth(1)
        .is_some_and(|a| a == "demo" || a == "study" || a == "train");
    let chosen = ["RAYON_NUM_THREADS", "CANDLE_NUM_THREADS"]
        .iter()
        .any(|v| std::env::var_os(v).is_some());
    if pipeline && !chosen {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

/// glibc serves allocations over 128 KiB (a 400x400 image) from fresh `mmap`s, whose
/// pages fault in zeroed on first write and go back to the kernel on free: the eye
/// tracker's per-frame images paid that on every frame. A higher threshold keeps
/// freed blocks in the heap for the next frame.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only sets allocator tunables; called before any thread starts.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 64 << 20);
            mallopt(M_TRIM_THRESHOLD, 256 << 20);
        }
    }
}
