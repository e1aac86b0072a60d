//! The `gazegrasp` command line: flags become a validated plan, then it runs.

use std::process::ExitCode;

fn main() -> ExitCode {
    one_inference_thread_for_the_pipeline();
    match gazegrasp::cli::run(std::env::args_os()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `demo` and `study` run GraspFormer's candle ops on one thread unless `RAYON_NUM_THREADS`
/// or `CANDLE_NUM_THREADS` says otherwise. In the study on two cores a grasp detection took
/// a median 71 ms with candle's two worker threads and 47 ms with one (the same 36 trials,
/// bit-identical outcomes), where `bench grasp`, back to back, is faster with two (41
/// against 46 ms). Set here, first thing, while the process has no other thread to race
/// the environment with.
fn one_inference_thread_for_the_pipeline() {
    let pipeline = std::env::args_os()
        .nth(1)
        .is_some_and(|a| a == "demo" || a == "study");
    let chosen = ["RAYON_NUM_THREADS", "CANDLE_NUM_THREADS"]
        .iter()
        .any(|v| std::env::var_os(v).is_some());
    if pipeline && !chosen {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}
