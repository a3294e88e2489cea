pub mod colored_pair;
pub mod milk;
