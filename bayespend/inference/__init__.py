"""From records to an optimum: noise, the start from the data, the likelihood, windows, the fit and the Laplace approximation (docs/design.md §3)."""
