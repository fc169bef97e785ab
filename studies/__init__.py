"""One module per study (thesis tables and figures, benchmarks); configs in ``studies/configs/*.toml``."""
