//! PROTOCOL.md's golden vectors are exactly what the encoder produces, and decode back.

mod examples;

use vservo_proto::{Decoder, encode};

/// The hex block following `<!-- golden: NAME -->` in PROTOCOL.md, as bytes.
fn documented(doc: &str, name: &str) -> Vec<u8> {
    let marker = format!("<!-- golden: {name} -->");
    let start = doc
        .find(&marker)
        .unwrap_or_else(|| panic!("PROTOCOL.md lacks {marker}"));
    let block = doc[start..]
        .split("```")
        .nth(1)
        .expect("a fenced block after the marker");
    block
        .lines()
        .skip(1) // the info string
        .flat_map(str::split_whitespace)
        .map(|h| u8::from_str_radix(h, 16).unwrap_or_else(|_| panic!("bad hex {h:?} in {name}")))
        .collect()
}

#[test]
fn encoder_produces_the_documented_bytes() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/PROTOCOL.md"))
        .expect("PROTOCOL.md beside the crate");
    let all = examples::all();
    assert_eq!(all.len(), 8, "one example per message kind");
    for (name, msg) in all {
        let mut wire = Vec::new();
        let n = encode(&msg, &mut wire).expect("encodes");
        assert_eq!(n, wire.len());
        assert_eq!(
            examples::hex_lines(&wire),
            examples::hex_lines(&documented(&doc, name)),
            "golden vector of {name}"
        );
        let (back, used) = Decoder::default()
            .decode(&wire)
            .expect("valid")
            .expect("complete");
        assert_eq!((back, used), (msg, wire.len()), "{name} decodes back");
    }
}

#[test]
fn payload_sizes_match_the_message_table() {
    let sizes: Vec<(&str, usize)> = examples::all()
        .into_iter()
        .map(|(name, msg)| {
            let mut wire = Vec::new();
            encode(&msg, &mut wire).unwrap();
            (name, wire.len() - vservo_proto::HEADER_LEN)
        })
        .collect();
    let expect = [
        ("hello", 50 + 3),
        ("reject", 12 + 4),
        ("command", 52),
        ("state", 92),
        ("frame", 32 + 4),
        ("stop", 16),
        ("heartbeat", 16),
        ("fault", 12 + 7),
    ];
    assert_eq!(sizes, expect);
}
