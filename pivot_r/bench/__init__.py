"""Benchmarks: `python -m pivot_r.bench sim` and `python -m pivot_r.bench model`.

Each prints figures and ratios measured in one run and writes data/results/bench_<name>.json. Timings
live here rather than in tests: machines are shared and noisy, so a ratio measured in one run is the
only comparison worth printing.
"""
