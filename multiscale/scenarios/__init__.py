"""Scenario kinds: one module per kind reads its TOML, runs it and writes its outputs (``runners.KINDS``)."""
