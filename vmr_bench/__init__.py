"""Benchmarks of the rasterizer backends (``vmr bench``); never collected by pytest.

- :mod:`vmr_bench.cases`: case builders (the same inputs for every backend).
- :mod:`vmr_bench.timing`: synchronized timers, summaries, peak-memory sampling.
- :mod:`vmr_bench.bm_raster`: the forward/backward benchmark and the dense baseline.
- :mod:`vmr_bench.report`: Markdown table, targets, JSON, plots.
- :mod:`vmr_bench.driver`: the command line (``add_bench_command``, ``main``).
"""
