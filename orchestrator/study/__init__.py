"""``orchestrate study``: the design study (docs/study.md)."""
