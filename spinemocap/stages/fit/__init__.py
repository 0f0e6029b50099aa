"""Fitting the tape model to one frame: template → MRF1 → MRF2 → checks → labels."""
