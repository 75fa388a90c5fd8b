"""Records: reading, validating and writing record files, video marker tracks, the shipped datasets (docs/design.md §2)."""
