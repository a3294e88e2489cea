//! Nothing to link: the benchmarks are under `benches/`.
