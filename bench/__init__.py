"""Benchmark suite of the engine: ``python bench/run.py`` (``make bench``)."""
