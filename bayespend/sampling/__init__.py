"""Sampling the posterior: emcee driven, its moves and chain backend, and the posterior's summaries (ArviZ is met only in sampling.posterior) (docs/design.md §3.5)."""
