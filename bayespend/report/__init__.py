"""Figures and pages: every figure (plots), the report of a run (pages) and its self-contained HTML (html)."""
