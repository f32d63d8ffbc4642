"""Fit measurements against the model: modal identification, FE model updating, MAC."""
