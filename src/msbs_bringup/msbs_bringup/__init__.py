"""Cross-package pieces of the MSBS workspace."""
