"""What the results say: residuals, identifiability, the discrepancy diagnosis, missing terms and calibration (docs/design.md §1.4, §4.3)."""
