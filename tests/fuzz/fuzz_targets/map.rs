//! `.map` reader: any bytes give a grid or an error that names the file (never a panic, never a
//! huge allocation); every grid read survives a round trip through `map_text`.
#![no_main]

use std::path::Path;

use eph::instance::movingai::{map_text, parse_map};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("f.map");
    match parse_map(path, data) {
        Ok(g) => {
            assert!(g.height() >= 1 && g.width() >= 1);
            assert_eq!(g.len(), g.height() * g.width());
            let again = parse_map(path, map_text(&g).as_bytes()).expect("map_text output parses");
            assert_eq!(again, g);
        }
        Err(e) => {
            let m = e.to_string();
            assert!(m.starts_with("f.map:"), "{m}");
            assert!(m.contains("\n  fix: "), "{m}");
        }
    }
});
