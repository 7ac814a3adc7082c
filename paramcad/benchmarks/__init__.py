"""Benchmark commands: measured speed and quality figures for docs/benchmarks.md.

One module a topic (``generate``, ``reconstruct``, ``semantics``, ...), each
with ``register(subparsers)`` adding ``paramcad benchmark <topic>``. Benchmarks
write JSON, Markdown tables and PNG plots under ``--out``; nothing here is run
by the default test suite (timings are measurements, not tests).
"""

__all__: list[str] = []
