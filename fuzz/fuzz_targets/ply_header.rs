//! PLY files from a generated header (element counts 0, small and huge; properties of every
//! type, lists with any count type; each format) and an arbitrary body: the reader's size
//! checks, not its tokenizer, are what this reaches.
#![no_main]
use libfuzzer_sys::arbitrary::{self, Arbitrary};
use libfuzzer_sys::fuzz_target;

#[path = "common/num.rs"]
mod num;
use num::Num;

#[derive(Debug, Arbitrary)]
enum Property {
    Scalar { kind: u8, name: u8 },
    List { count: u8, item: u8 },
}

#[derive(Debug, Arbitrary)]
struct Element {
    name: u8,
    count: Num,
    properties: Vec<Property>,
}

#[derive(Debug, Arbitrary)]
struct Header {
    format: u8,
    elements: Vec<Element>,
    body: Vec<u8>,
}

const TYPES: [&str; 10] = [
    "char", "uchar", "short", "ushort", "int", "uint", "float", "double", "float32", "int128",
];
const NAMES: [&str; 8] = ["x", "y", "z", "nx", "red", "green", "blue", "other"];
const ELEMENTS: [&str; 3] = ["vertex", "face", "edge"];
const FORMATS: [&str; 4] = [
    "ascii",
    "binary_little_endian",
    "binary_big_endian",
    "binary_middle_endian",
];

fn pick<'a>(list: &[&'a str], i: u8) -> &'a str {
    list[i as usize % list.len()]
}

fuzz_target!(|h: Header| {
    let mut text = format!("ply\nformat {} 1.0\n", pick(&FORMATS, h.format));
    for e in h.elements.iter().take(4) {
        text += &format!("element {} {}\n", pick(&ELEMENTS, e.name), e.count.text());
        for p in e.properties.iter().take(10) {
            text += &match p {
                Property::Scalar { kind, name } => {
                    format!("property {} {}\n", pick(&TYPES, *kind), pick(&NAMES, *name))
                }
                Property::List { count, item } => format!(
                    "property list {} {} vertex_indices\n",
                    pick(&TYPES, *count),
                    pick(&TYPES, *item)
                ),
            };
        }
    }
    text += "end_header\n";
    let mut bytes = text.into_bytes();
    bytes.extend_from_slice(&h.body);
    if let Ok((mesh, _)) = posepipe_cloud::ply::parse_ply(&bytes) {
        assert!(mesh.vertices.check_consistent().is_ok());
        let n = mesh.vertices.len() as u32;
        assert!(mesh.faces.iter().flatten().all(|&v| v < n));
    }
});
