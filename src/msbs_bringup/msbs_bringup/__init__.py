"""Cross-package pieces of the MSBS workspace: runner, recorder, reports, YAML."""
