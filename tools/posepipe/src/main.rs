//! `posepipe`: the command-line front end (its commands are the library's, `src/lib.rs`).

fn main() -> std::process::ExitCode {
    posepipe_cli::main()
}
