"""Benchmarks, apart from the library: `python -m a3c.bench.<name>` (master, worker, scaling, transport, sb3)."""
