//! PCD files from a generated header (fields with counts and sizes 0, small and huge, widths
//! and point counts past the body, each DATA kind) and an arbitrary body: the reader's size
//! checks, not its tokenizer, are what this reaches.
#![no_main]
use libfuzzer_sys::arbitrary::{self, Arbitrary};
use libfuzzer_sys::fuzz_target;

#[path = "common/num.rs"]
mod num;
use num::Num;

#[derive(Debug, Arbitrary)]
struct Field {
    name: u8,
    size: u8,
    kind: u8,
    count: Num,
}

#[derive(Debug, Arbitrary)]
struct Header {
    fields: Vec<Field>,
    width: Num,
    height: Num,
    points: Option<Num>,
    data: u8,
    body: Vec<u8>,
}

const NAMES: [&str; 8] = ["x", "y", "z", "rgb", "rgba", "normal_x", "curvature", "_"];
const SIZES: [&str; 7] = ["0", "1", "2", "4", "8", "3", "18446744073709551615"];
const KINDS: [&str; 4] = ["F", "U", "I", "Q"];
const DATA: [&str; 4] = ["ascii", "binary", "binary_compressed", "binary_scrambled"];

fn pick<'a>(list: &[&'a str], i: u8) -> &'a str {
    list[i as usize % list.len()]
}

fuzz_target!(|h: Header| {
    let fields = &h.fields[..h.fields.len().min(8)];
    let line = |key: &str, f: &dyn Fn(&Field) -> String| {
        let v: Vec<String> = fields.iter().map(f).collect();
        format!("{key} {}\n", v.join(" "))
    };
    let mut text = String::from("VERSION 0.7\n");
    text += &line("FIELDS", &|f| pick(&NAMES, f.name).into());
    text += &line("SIZE", &|f| pick(&SIZES, f.size).into());
    text += &line("TYPE", &|f| pick(&KINDS, f.kind).into());
    text += &line("COUNT", &|f| f.count.text());
    text += &format!("WIDTH {}\nHEIGHT {}\n", h.width.text(), h.height.text());
    text += "VIEWPOINT 0 0 0 1 0 0 0\n";
    if let Some(p) = &h.points {
        text += &format!("POINTS {}\n", p.text());
    }
    text += &format!("DATA {}\n", pick(&DATA, h.data));
    let mut bytes = text.into_bytes();
    bytes.extend_from_slice(&h.body);
    if let Ok((cloud, _)) = posepipe_cloud::pcd::parse_pcd(&bytes) {
        assert!(cloud.check_consistent().is_ok());
    }
});
