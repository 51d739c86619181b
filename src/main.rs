use clap::Parser;

mod cli;

fn main() {
    let args = cli::Cli::parse();
    if let Err((msg, code)) = cli::run(args) {
        eprintln!("caql: {msg}");
        std::process::exit(code);
    }
}
