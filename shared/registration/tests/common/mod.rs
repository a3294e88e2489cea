pub mod milk;
