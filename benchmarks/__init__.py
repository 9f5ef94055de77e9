"""Benchmarks of mpc-gym (scripts; the benchmark library is :mod:`benchmarks.suite`)."""
