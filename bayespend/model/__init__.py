"""The pendulum model: parameters and equations of motion, forcing, extensions (the discrepancy library) and priors (docs/design.md §1, §4.1)."""
