"""Benchmarks of the rasterizer backends (``vmr bench``); never collected by pytest.

- :mod:`benchmarks.cases`: case builders (the same inputs for every backend).
- :mod:`benchmarks.timing`: synchronized timers, summaries, peak-memory sampling.
- :mod:`benchmarks.bm_raster`: the forward/backward benchmark and the dense baseline.
- :mod:`benchmarks.report`: Markdown table, targets, JSON, plots.
- :mod:`benchmarks.driver`: the command line (``add_bench_command``, ``main``).
"""
