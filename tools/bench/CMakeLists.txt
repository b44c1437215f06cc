# Google Benchmark programs; figures go to docs/benchmarks.md.

# Publish -> receive latency through rivermap::dds (two participants, one
# process, loopback); --path=interprocess|interprocess-noshm|intraprocess picks the path.
rivermap_benchmark(bench_dds SOURCES bench_dds.cpp DEPS rivermap_dds)

# Replay scheduler overhead per delivered message, with and without a sink.
rivermap_benchmark(bench_replay SOURCES bench_replay.cpp DEPS rivermap_runtime)
