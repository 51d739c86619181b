use clap::Parser;

mod cli;

fn main() {
    // Mesa's device-select Vulkan layer prints a harmless error on every adapter probe where
    // XDG_RUNTIME_DIR is unset (headless machines, CI); caql picks adapters itself.
    if std::env::var_os("NODEVICE_SELECT").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
    // Output piped into `head` and closed early ends the process quietly, as for other tools,
    // rather than as a panic on the next print.
    // SAFETY: restoring a default disposition before any thread exists.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let args = match cli::Cli::try_parse() {
        Ok(a) => a,
        Err(e) => cli::usage_exit(e),
    };
    if let Err((msg, code)) = cli::run(args) {
        eprintln!("caql: {msg}");
        std::process::exit(code);
    }
}
