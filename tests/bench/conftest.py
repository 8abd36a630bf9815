# The benchmarks here run on demand (python tests/bench/bench_bake.py), never under pytest:
# they take minutes and need node. Their names do not match test_*.py; this makes it explicit.
collect_ignore_glob = ["bench_*.py", "node_modules"]
