"""Benchmarks: each prints ratios against a baseline run side by side on this machine."""
