//! Arbitrary bytes into the wire decoder: it must never panic, and every
//! message it accepts must survive a round trip through its own framing.
#![no_main]

use libfuzzer_sys::fuzz_target;
use roboevi::link::protocol::{Decoder, Message};

fuzz_target!(|bytes: &[u8]| {
    let mut decoder = Decoder::new();
    let mut accepted = Vec::new();
    decoder.feed(bytes, |m| accepted.push(m));
    for m in accepted {
        let mut again = Decoder::new();
        let mut back: Vec<Message> = Vec::new();
        again.feed(&m.frame(), |m| back.push(m));
        // NaN floats compare unequal; compare the frames instead.
        assert_eq!(back.len(), 1, "{m:?}");
        assert_eq!(back[0].frame(), m.frame(), "{m:?}");
        assert_eq!(again.bad_frames, 0);
    }
});
