//! Every decoder on arbitrary input: none may panic. Run with
//! `cargo +nightly fuzz run decode` from `protocol/`. The proptests in
//! `src/wire.rs` cover the same on stable.
#![no_main]

use libfuzzer_sys::fuzz_target;
use wildfix_protocol::{decode_assignment, decode_fix, decode_frame, decode_status, jpeg, keys};

fuzz_target!(|data: &[u8]| {
    let _ = decode_frame(data);
    let _ = decode_fix(data);
    let _ = decode_status(data);
    let _ = decode_assignment(data);
    let _ = jpeg::parse_header(data);
    if let Ok(key) = std::str::from_utf8(data) {
        let _ = keys::parse_uav_key(key);
        let _ = keys::parse_edge_key(key);
    }
    // Bodies behind a valid envelope, so postcard and validation see the input too.
    for kind in 1..=4u8 {
        let mut msg = Vec::with_capacity(data.len() + 5);
        msg.extend_from_slice(&wildfix_protocol::wire::MAGIC);
        msg.extend_from_slice(&wildfix_protocol::PROTOCOL_VERSION.to_be_bytes());
        msg.push(kind);
        msg.extend_from_slice(data);
        let _ = decode_frame(&msg);
        let _ = decode_fix(&msg);
        let _ = decode_status(&msg);
        let _ = decode_assignment(&msg);
    }
});
