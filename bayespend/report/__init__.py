"""Figures and pages: every figure, the report of a run and its self-contained HTML.

The figures are in the ``*_plots`` modules, one per concept, on the shared
:mod:`~bayespend.report.figure`; the sections of the pages in
:mod:`~bayespend.report.run_sections` and
:mod:`~bayespend.report.discrepancy_sections`; the files each command writes
in :mod:`~bayespend.report.pages`; the HTML page in :mod:`~bayespend.report.html`.
"""
