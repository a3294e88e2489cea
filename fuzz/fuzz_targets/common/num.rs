//! A header number as the structure-aware targets write it: 0, small, any 32-bit, or huge.

use libfuzzer_sys::arbitrary::{self, Arbitrary};

#[derive(Debug, Arbitrary)]
pub enum Num {
    Zero,
    Small(u8),
    Huge(u64),
    Word(u32),
}

impl Num {
    pub fn text(&self) -> String {
        match self {
            Num::Zero => "0".into(),
            Num::Small(v) => v.to_string(),
            Num::Huge(v) => v.to_string(),
            Num::Word(v) => v.to_string(),
        }
    }
}
