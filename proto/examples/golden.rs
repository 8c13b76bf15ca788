//! Prints the golden vectors of PROTOCOL.md: `cargo run -p vservo-proto --example golden`.
//!
//! The examples are the same as in `tests/golden.rs`, which checks that PROTOCOL.md holds exactly
//! these bytes.

#[path = "../tests/examples/mod.rs"]
mod examples;

fn main() {
    for (name, msg) in examples::all() {
        let mut wire = Vec::new();
        vservo_proto::encode(&msg, &mut wire).expect("examples encode");
        println!(
            "<!-- golden: {name} -->\n```text\n{}\n```\n",
            examples::hex_lines(&wire)
        );
    }
}
