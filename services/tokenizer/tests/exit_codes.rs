//! `wmwatch-tokenizer`'s exit codes (README, "Exit codes"; `wmwatch tokenizer` is tested with the
//! `wmwatch` binary): `--help` exits 0, a bad command line or config file exits 2 with one line.

#[test]
fn exit_codes_are_the_documented_ones() {
    wmwatch_runtime::service::check_exit_codes(
        env!("CARGO_BIN_EXE_wmwatch-tokenizer"),
        "wmwatch-tokenizer",
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")),
    );
}
