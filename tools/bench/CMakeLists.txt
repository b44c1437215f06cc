# Google Benchmark programs; figures go to docs/benchmarks.md.
