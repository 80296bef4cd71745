"""Anthropose benchmarks (``make bench`` = ``python -m benchmarks``); not tests: timings never fail CI."""
