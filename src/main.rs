//! The `bevplace-edge` command line.

/// The allocator of the memory policy (bevplace_edge::memory).
#[global_allocator]
static GLOBAL: bevplace_edge::memory::Allocator = bevplace_edge::memory::ALLOCATOR;

fn main() -> std::process::ExitCode {
    bevplace_edge::memory::loading();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    // A write past the file-size limit (ulimit -f) then fails with an error the command reports and
    // cleans up after, instead of the signal killing the process.
    // Output into a closed pipe (`map info MAP | head`) ends the process quietly, as other Unix
    // tools do, instead of a panic in println!.
    // SAFETY: restoring a signal's default disposition at start, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    if let Err(e) = signal_hook::flag::register(signal_hook::consts::SIGXFSZ, flag) {
        log::warn!("cannot handle SIGXFSZ: {e}");
    }
    match bevplace_edge::cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", bevplace_edge::cli::error_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
}
