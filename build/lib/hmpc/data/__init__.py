"""Data: self-supervised collection and the trial datasets on disk (loading, checks, splits)."""
