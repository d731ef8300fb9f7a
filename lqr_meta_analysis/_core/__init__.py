"""Plumbing shared by every layer: atomic files, JSON values, escaping, validation, display hooks.

Private: nothing here is public API, and nothing here imports another part of the package
except :mod:`lqr_meta_analysis.errors`.
"""
