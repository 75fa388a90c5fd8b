"""Simulating the model: the compiled fast path, the SciPy reference, synthetic records and the tools of chaos (docs/design.md §5.2)."""
